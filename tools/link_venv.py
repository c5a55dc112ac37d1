"""Make the colcon-installed packages importable from anywhere in the venv running this script:
write ``elbow_motor_program.pth`` into its site-packages, one line per installed package
(``install/<pkg>/lib/pythonX.Y/site-packages``), relative to site-packages, so the file points at
the repository that holds the venv (a venv shared between clones by a symlink serves each clone
its own install). Idempotent. ``make test``, ``make demo`` and ``make nodes`` run it.

    .venv/bin/python tools/link_venv.py
"""

import os
import sys
import sysconfig
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("elbow_motor_program", "elbow_motor_program_interfaces")
PTH_NAME = "elbow_motor_program.pth"


def main():
    site = sysconfig.get_paths()["purelib"]  # as the venv sees itself: the symlink, not its target
    version = f"python{sys.version_info.major}.{sys.version_info.minor}"
    repo = str(REPO)
    lines = [os.path.relpath(os.path.join(repo, "install", package, "lib", version, "site-packages"),
                             site) for package in PACKAGES]
    path = Path(site) / PTH_NAME
    text = "".join(line + "\n" for line in lines)
    if not path.is_file() or path.read_text() != text:
        path.write_text(text)
        print(f"link_venv.py: {path} -> {', '.join(lines)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
