"""Monte Carlo over the model parameters the paper leaves open or gives without a tolerance
(issue 20, item 5): how robust is each verdict?

Parameters (:data:`PARAMETERS`), each drawn uniformly within +-20 % of its value, flexor and
extensor apart (so the samples break the symmetry the defaults have): the RI gains r_f, r_e
(not given), the resting co-activation c_rest (not given), the torque offsets b_f, b_e (not
given; the defaults 0 cancel, so they are drawn as +-20 % of one muscle's resting torque
m kappa c_rest / 2 = 3.75 N*m, i.e. within +-0.75 N*m), B's factor viscosity_ratio (Table 1's
0.03 without a tolerance) and kappa_f, kappa_e (Table 1's 250 N*m/rad). A Latin hypercube of
``samples`` points (scipy ``qmc.LatinHypercube``, seeded) plus the nominal parameters as
sample 0. With unequal flexor and extensor the rest postures of the boundary conditions hold
beta off theta (:func:`~elbow_motor_program.core.planning.request.rest_posture`).

Each sample computes the reproduction's movements (:data:`SETTINGS`, the quick set with the
near-limit family) in one worker process (``workers=0``: its own planner, no pool) and grades
every claim; the verdicts are stored with the sample (resumable: the CLI's ``montecarlo`` runs
:func:`evaluate` on :mod:`elbow_motor_program.cluster.sampling`). A verdict *survives* if at
least :data:`SURVIVES` of the samples that could be
planned give it the nominal sample's verdict.
"""

from dataclasses import replace
import time

import numpy as np

from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.reproduction import reproduce
from elbow_motor_program.reproduction.analysis import ParallelRunner
from elbow_motor_program.reproduction.claims import claims
from elbow_motor_program.reproduction.survival import CODES, SURVIVES, claims_digest

#: (parameter, low, high) of the draw, SI units.
_N = ModelParameters()
_REST_TORQUE = 0.5 * _N.m_f * _N.kappa_f * _N.c_rest
PARAMETERS = (
    ("r_f", 0.8 * _N.r_f, 1.2 * _N.r_f),
    ("r_e", 0.8 * _N.r_e, 1.2 * _N.r_e),
    ("c_rest", 0.8 * _N.c_rest, 1.2 * _N.c_rest),
    ("b_f", -0.2 * _REST_TORQUE, 0.2 * _REST_TORQUE),
    ("b_e", -0.2 * _REST_TORQUE, 0.2 * _REST_TORQUE),
    ("viscosity_ratio", 0.8 * _N.viscosity_ratio, 1.2 * _N.viscosity_ratio),
    ("kappa_f", 0.8 * _N.kappa_f, 1.2 * _N.kappa_f),
    ("kappa_e", 0.8 * _N.kappa_e, 1.2 * _N.kappa_e),
)

#: The movements each sample computes: the quick set, with the near-limit family.
SETTINGS = replace(reproduce.QUICK, workers=0)

SEED = 20


def draw(samples, seed=SEED):
    """[{name: value}]: the nominal parameters, then a Latin hypercube of ``samples`` points."""
    from scipy.stats import qmc
    points = qmc.LatinHypercube(d=len(PARAMETERS), seed=seed).random(samples)
    low = np.array([p[1] for p in PARAMETERS])
    high = np.array([p[2] for p in PARAMETERS])
    values = qmc.scale(points, low, high) if samples else np.empty((0, len(PARAMETERS)))
    nominal = {name: getattr(_N, name) for name, _, _ in PARAMETERS}
    return [nominal] + [{name: float(v) for (name, _, _), v in zip(PARAMETERS, row)}
                        for row in values]


def config(samples, seed=SEED):
    """What identifies a run (the store refuses to resume another)."""
    return {"parameters": [list(p) for p in PARAMETERS], "samples": samples, "seed": seed,
            "settings": repr(SETTINGS), "survives": SURVIVES}


__all__ = ["PARAMETERS", "SETTINGS", "SURVIVES", "config", "draw", "evaluate"]


def evaluate(sample):
    """In a worker: the verdicts of every claim with the parameters ``sample`` ({name: value})
    as one letter each (:data:`CODES`, in claim order; the nominal sample, all parameters at
    their defaults, also stores the claims), and a few numbers. Raises if the movements cannot
    be planned (the store then holds the sentence)."""
    start = time.perf_counter()
    params = ModelParameters().replace(**sample)
    with ParallelRunner(0, SETTINGS.intervals) as runner:
        results = reproduce.compute(SETTINGS, params, runner=runner)
    found = claims(results)
    keys = [[c.figure, c.paper] for c in found]
    result = {"codes": "".join(CODES[c.verdict] for c in found), "claims_digest": claims_digest(keys),
              "numbers": {"fastest_s": results.shortest.duration,
                          "fig5_literal_ph": results.fig5.program.request.p_h,
                          "fig5_shifted_ph": results.fig5_shifted.program.request.p_h},
              "solves": results.solves, "compute_s": time.perf_counter() - start}
    if all(sample[name] == getattr(_N, name) for name, _, _ in PARAMETERS):
        result["claims"] = keys
    return result


