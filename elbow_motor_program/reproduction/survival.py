"""How robust each verdict is over a Monte Carlo's samples (:mod:`.monte_carlo`): the store's
records read back into verdict counts, the share of samples agreeing with the nominal verdict,
and the report's section."""

import hashlib
import json

import numpy as np

from elbow_motor_program.reproduction.claims import (CONFIRMED, NOT_CONFIRMED, NOT_COUNTED, PARTLY,
                                                     VERDICTS)

#: A verdict survives if this fraction of the plannable samples agree with the nominal one.
SURVIVES = 0.9

#: One letter per verdict in a stored sample.
CODES = {CONFIRMED: "C", PARTLY: "P", NOT_CONFIRMED: "N", NOT_COUNTED: "-"}


def claims_digest(keys):
    """A short digest of the claims' (figure, sentence) list: samples graded on other claims
    do not mix."""
    return hashlib.sha256(json.dumps(keys).encode()).hexdigest()[:16]


def summarise(records):
    """({claim key: {verdict: count}} over the plannable samples, {claim key: nominal verdict},
    [(index, error)] of the samples that could not be planned, [compute time per sample]) of a
    store's records. The claims come from the nominal sample (index 0); a sample graded on
    other claims counts as failed."""
    verdict_of = {code: verdict for verdict, code in CODES.items()}
    nominal_record = records.get(0, {}).get("result", {})
    keys = [tuple(k) for k in nominal_record.get("claims", [])]
    digest = nominal_record.get("claims_digest")
    tally = {key: dict.fromkeys(VERDICTS, 0) for key in keys}
    nominal = ({key: verdict_of[code] for key, code in zip(keys, nominal_record["codes"])}
               if keys else {})
    failed, walls = [], []
    for index, record in sorted(records.items()):
        result = record["result"]
        if "error" in result or result.get("claims_digest") != digest:
            failed.append((index, result.get("error", "graded on other claims")))
            continue
        walls.append(record["wall_s"])
        for key, code in zip(keys, result["codes"]):
            tally[key][verdict_of[code]] += 1
    return tally, nominal, failed, walls


def survival(tally, nominal):
    """{claim key: fraction of the samples agreeing with the nominal verdict}."""
    return {key: counts[nominal[key]] / max(sum(counts.values()), 1)
            for key, counts in tally.items() if key in nominal}


def section(store, found):
    """The report's *Monte Carlo over the open parameters* section from a store
    (:func:`elbow_motor_program.cluster.sampling.read_store`'s (header, records))."""
    header, records = store
    tally, nominal, failed, walls = summarise(records)
    if not tally:
        return []
    agree = survival(tally, nominal)
    planned = len(records) - len(failed)
    report_keys = {c.key: c for c in found}
    ranges = ", ".join(f"{name} {low:.4g}-{high:.4g}" for name, low, high in
                       header["config"]["parameters"])
    lines = [
        "## Monte Carlo over the open parameters",
        "",
        f"{len(records) - 1} samples (a Latin hypercube, seed {header['config']['seed']}) and the "
        f"nominal parameters, uniform within: {ranges} (SI units: ±20 % of each value, flexor "
        "and extensor apart; b_f, b_e ±20 % of one muscle's resting torque m κ c_rest / 2, "
        "since their default 0 has no scale). Each sample plans the quick set of movements "
        "(as `make test` does, with the near-limit family) and grades every claim "
        f"(`elbow-motor-program montecarlo`, on Dask, resumable). {planned} of "
        f"{len(records)} could be planned"
        + (": " + "; ".join(f"sample {i}: {e[:160]}" for i, e in failed[:3]) if failed else "")
        + f". A verdict survives if at least {SURVIVES:.0%} of them give the nominal verdict. "
        f"Cost: {np.median(walls):.0f} s per sample (median; {min(walls):.0f}-{max(walls):.0f} s), "
        "each on one worker process, under the machine's load during the run (README: the "
        "cost measured alone and the scaling from 1 to 2 workers).",
        "",
        "| Claim | nominal (quick set) | report | samples agreeing | verdicts over the samples | survives |",
        "|---|---|---|---|---|---|",
    ]
    survivors = 0
    for key, counts in tally.items():
        if key not in nominal:
            continue
        share = agree[key]
        ok = share >= SURVIVES
        survivors += ok
        spread = ", ".join(f"{v} {n}" for v, n in counts.items() if n)
        in_report = report_keys[key].verdict if key in report_keys else "—"
        name = f"{key[0]}: {key[1]}".replace("|", "\\|")
        lines.append(f"| {name} | {nominal[key]} | {in_report} | {share:.0%} | {spread} | "
                     f"{'yes' if ok else '**no**'} |")
    graded = [key for key in nominal if nominal[key] != NOT_COUNTED]
    fallen = [key for key in graded if agree[key] < SURVIVES]
    kept = [key for key in graded if agree[key] >= SURVIVES]
    confirmed_kept = [key for key in kept if nominal[key] == CONFIRMED]
    differs = [key for key in nominal if key in report_keys
               and report_keys[key].verdict != nominal[key]]
    text = (f"{survivors} of {len(agree)} verdicts survive; of the {len(graded)} graded ones "
            f"{len(kept)} survive ({len(confirmed_kept)} of them confirmations) and "
            f"{len(fallen)} do not: " + "; ".join(f"{k[0]}, \"{k[1].rstrip('.')}\" "
                                                f"({agree[k]:.0%})" for k in fallen) + ".")
    if differs:
        text += (" The quick set's nominal verdict differs from the report's (the full set) for "
                 + "; ".join(f"{k[0]}, \"{k[1].rstrip('.')}\"" for k in differs)
                 + " (the quick set has fewer movements, see tests/test_reproduction.py).")
    lines += ["", text, ""]
    return lines
