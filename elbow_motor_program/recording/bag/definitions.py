"""Message definitions and type hashes of installed interfaces, for a bag's schema records: the
rosidl files installed in ``<prefix>/share/<package>/`` (found with ament_index_python):
``msg/<Name>.msg``, ``srv/<Name>.srv`` (split at ``---`` for ``<Name>_Request`` and
``<Name>_Response``) and the generated ``<Name>.json`` for the RIHS01 hash."""

import functools
import json
from pathlib import Path
import re

from elbow_motor_program.core.errors import LogError

DEFINITION_SEPARATOR = "=" * 80 + "\n"
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 "
    "string wstring".split())
_SRV_SEPARATOR = re.compile(r"^---[ \t]*\r?\n?", re.MULTILINE)

# -- interface definitions ---------------------------------------------------------------------
def split_type(type_name):
    """(package, kind, name) of ``pkg/msg/Name``, ``pkg/srv/Name_Request`` or ``pkg/Name``."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts.insert(1, "msg")
    if len(parts) != 3 or parts[1] not in ("msg", "srv") or not all(parts):
        raise LogError(f"type name {type_name!r} is not of the form package/msg/Name "
                       f"or package/srv/Name_Request|_Response")
    return tuple(parts)


def _share(package):
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError:
        raise LogError(f"interface package {package!r} is not installed (not in the ament "
                       f"index of AMENT_PREFIX_PATH)") from None


def _read(path):
    try:
        return path.read_text()
    except OSError as error:
        raise LogError(f"cannot read interface file {path}: {error.strerror}") from None


@functools.lru_cache(maxsize=None)
def _interface_text(type_name):
    """The .msg text of a message type, or the request/response part of a .srv file."""
    package, kind, name = split_type(type_name)
    if kind == "msg":
        return _read(_share(package) / "msg" / f"{name}.msg")
    base, _, part = name.rpartition("_")
    if part not in ("Request", "Response", "Event") or not base:
        raise LogError(f"{type_name}: only the _Request, _Response and _Event messages of a "
                       f"service have a definition here")
    if part == "Event":  # service introspection: what rosidl generates, as rosbag2 writes it
        return (f"service_msgs/msg/ServiceEventInfo info\n"
                f"{package}/srv/{base}_Request[<=1] request\n"
                f"{package}/srv/{base}_Response[<=1] response\n")
    path = _share(package) / "srv" / f"{base}.srv"
    sections = _SRV_SEPARATOR.split(_read(path), maxsplit=1)
    if len(sections) != 2:
        raise LogError(f"{path} has no '---' line between request and response")
    return sections[0 if part == "Request" else 1]


def _dependencies(text, package):
    """The normalised ``pkg/msg/Name`` (or ``pkg/srv/Name_Request``) types of the fields of a
    .msg text."""
    found = set()
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        base = tokens[0].split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        parts = base.split("/")
        if len(parts) == 1:
            found.add("/".join((package, "msg", base)))
        else:  # pkg/Name or pkg/msg/Name; pkg/srv/Name_Request in a service event
            found.add("/".join((parts[0], parts[1] if len(parts) == 3 else "msg", parts[-1])))
    return found


@functools.lru_cache(maxsize=None)
def message_definition(type_name):
    """Full ``ros2msg`` definition text of ``type_name``: its own text, then every nested type
    once (depth first, sorted), each after ``===...\\nMSG: pkg/msg/Name``, as rosbag2 writes."""
    seen = set()

    def expand(name, text):
        for dependency in sorted(_dependencies(text, split_type(name)[0]) - seen):
            if dependency in seen:  # added while expanding an earlier sibling
                continue
            seen.add(dependency)
            text += (f"\n{DEFINITION_SEPARATOR}MSG: {dependency}\n"
                     + expand(dependency, _interface_text(dependency)))
        return text

    return expand(type_name, _interface_text(type_name))


@functools.lru_cache(maxsize=None)
def type_hash(type_name):
    """The RIHS01 type hash that rosidl generated for ``type_name`` ('' if not installed)."""
    package, kind, name = split_type(type_name)
    base = name.rpartition("_")[0] if kind == "srv" else name
    path = _share(package) / kind / f"{base}.json"
    try:
        hashes = json.loads(path.read_text())["type_hashes"]
    except (OSError, ValueError, KeyError):
        return ""
    full_name = "/".join((package, kind, name))
    return next((entry["hash_string"] for entry in hashes if entry["type_name"] == full_name), "")
