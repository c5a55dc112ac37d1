"""What the second grading round (issue 20) changed: the verdicts of the report before it
(commit f134032, 45 claims: 32 confirmed, 9 partly, 4 not confirmed), which new claims were
split from which old ones, and why each grading changed. The report lists the changes
(:func:`changes`), the verdicts after coming from the computation."""

#: Commit of the report graded the old way.
BEFORE = "f134032"

_C, _P, _N = "confirmed", "partly confirmed", "not confirmed"

#: {(figure, paper sentence): verdict} of the report before the change.
PREVIOUS = {
    ("Fig. 2", "The fastest 36° movement at P_h = 1 takes about 0.2 s (Fig. 2: about 220 ms)."): _C,
    ("Fig. 2", "Sigmoidal trajectory with a bell-shaped velocity profile."): _C,
    ("Fig. 2", "The velocity is asymmetric: a shorter acceleration phase, a longer deceleration "
               "phase."): _C,
    ("Fig. 2", "The accelerating torque is much larger than the braking torque; a greater agonist "
               "input starts the movement, a smaller antagonist input stops it."): _C,
    ("Fig. 2", "The equilibrium trajectory leads, then lags the joint ('N' shape), and overshoots "
               "the final position to set the terminal posture."): _C,
    ("Fig. 2", "The equilibrium trajectory reaches the boundary of constraint (10) during both "
               "acceleration and deceleration."): _C,
    ("Fig. 2", "Triphasic muscle inputs: agonist burst, antagonist burst, agonist burst."): _C,
    ("Fig. 2", "The optimal excitation is a three-pulse signal that sets the rhythm of the "
               "bursts."): _C,
    ("Fig. 2", "Joint stiffness increases during the movement with the rhythm of the triphasic "
               "activity."): _C,
    ("Fig. 2", "The overshoot of the equilibrium trajectory is less with slower movements."): _C,
    ("Fig. 2", "The asymmetry of the velocity profile arises from the joint viscosity "
               "(Sect. 5)."): _N,
    ("Fig. 2", "When the equilibrium trajectory varies most (start and end of the movement) the "
               "joint stiffness is low; where it varies little (mid-movement) the stiffness is "
               "high (Sect. 5)."): _C,
    ("Fig. 2", "The final overshoot of the equilibrium trajectory is small (Sect. 5)."): _P,
    ("Fig. 3", "RI gains from 0.5 to 5.0 have little effect on the kinematics."): _P,
    ("Fig. 3", "Joint stiffness, muscle inputs and excitation pulses are virtually unaffected by "
               "the RI gain."): _P,
    ("Fig. 3", "A smaller gain needs a larger excursion of the equilibrium trajectory."): _C,
    ("Fig. 3", "r (beta - theta) is invariant."): _P,
    ("Fig. 3", "The cost decreases as the RI gain increases."): _C,
    ("Fig. 4", "Qualitative features are kept for every pulse height (0.4 s, 36°): triphasic "
               "inputs, bell-shaped velocity (three pulses)."): _C,
    ("Fig. 4", "A greater pulse height induces a quicker acceleration."): _C,
    ("Fig. 4", "Joint stiffness is elevated with increased pulse height."): _C,
    ("Fig. 4", "Muscle activations are elevated with increased pulse height."): _C,
    ("Fig. 4", "A greater pulse height elicits a higher level of co-contraction."): _P,
    ("Fig. 4", "The excitation pulses lengthen as the pulse height decreases."): _C,
    ("Fig. 4", "The cost decreases monotonically with increased pulse height."): _C,
    ("Fig. 5", "After scaling, the deceleration phases line up very well; the differences are "
               "mainly in the acceleration phase."): _P,
    ("Fig. 5", "As the pulse height decreases, the rising edge rotates counterclockwise about the "
               "reference's."): _C,
    ("Fig. 5", "The pulse height that scales best is about 0.3."): _P,
    ("Fig. 6", "With the pulse height tuned, the scaled velocity profiles of 36° movements from "
               "0.22 to 0.5 s superimpose well with the reference."): _C,
    ("Fig. 6", "The tuned pulse height decreases as the duration increases (the magnitude of "
               "muscle activation decreases with it)."): _C,
    ("Fig. 6", "As the movement duration increases, the joint stiffness decreases."): _P,
    ("Fig. 6", "The triphasic pattern of the muscle inputs is preserved."): _C,
    ("Fig. 6", "The pulses lengthen for a smaller pulse height."): _C,
    ("Fig. 6", "A higher speed is associated with a greater agonist activation."): _C,
    ("Fig. 7", "At a fixed pulse height (0.3), movements of 24° to 72° with tuned durations are "
               "well scaled: a larger distance needs no greater pulse height."): _C,
    ("Fig. 7", "All movements have the same rate of initial acceleration (fixed pulse "
               "amplitude)."): _N,
    ("Fig. 7", "For movements of a larger distance the movement duration is increased."): _N,
    ("Fig. 7", "The duration of the excitation pulses increases with the distance."): _N,
    ("Fig. 7", "The triphasic pattern holds for every amplitude."): _C,
    ("Fig. 7", "The joint stiffness and the magnitude of muscle activation are slightly different "
               "for a greater distance."): _P,
    ("Fig. 7", "A higher speed is associated with a greater agonist activation."): _C,
    ("Fig. 7, near the limit", "All movements have the same rate of initial acceleration (fixed "
                               "pulse amplitude)."): _C,
    ("Fig. 7, near the limit", "For movements of a larger distance the movement duration is "
                               "increased."): _C,
    ("Fig. 7, near the limit", "The duration of the excitation pulses increases with the "
                               "distance."): _C,
    ("Fig. 7, near the limit", "The triphasic pattern holds for every amplitude."): _C,
}

_TORQUE = ("Fig. 2", "The accelerating torque is much larger than the braking "
                                  "torque; a greater agonist input starts the movement, a smaller "
                                  "antagonist input stops it.")
_N_SHAPE = ("Fig. 2", "The equilibrium trajectory leads, then lags the joint ('N' shape), and "
                      "overshoots the final position to set the terminal posture.")
_VISCOSITY = ("Fig. 2", "The asymmetry of the velocity profile arises from the joint viscosity "
                        "(Sect. 5).")
_BEST = ("Fig. 5", "The pulse height that scales best is about 0.3.")

#: {new claim key: the old claim it was split from}.
SPLIT_FROM = {
    ("Fig. 2", "The torque that accelerates the joint is much larger than the torque that brakes "
               "it."): _TORQUE,
    ("Fig. 2", "A greater agonist input starts the movement, a smaller antagonist input stops "
               "it."): _TORQUE,
    ("Fig. 2", "The equilibrium trajectory leads the joint, then lags behind it ('N' shape)."):
        _N_SHAPE,
    ("Fig. 2", "The equilibrium trajectory overshoots the final position at the end of the "
               "movement."): _N_SHAPE,
    ("Fig. 2", "The imbalance of the accelerating and braking torques arises from the joint "
               "viscosity (Sect. 4.1)."): _VISCOSITY,
    ("Fig. 5", "Of the pulse heights drawn, 0.3 scales best with the reference."): _BEST,
}

_LITERAL = ("graded on the literal eqs. (16)-(17) (from t = 0), as the paper measures; before, on "
            "the project's time-shifted measure, now the extension beside it")

#: {claim key (new) or figure: why its grading changed}. A figure key covers all its claims.
WHY = {
    "Fig. 6": "the family tuned on the literal measure and " + _LITERAL
              + "; a statement about the family is counted only if it is well scaled (E < 0.03)",
    "Fig. 7": "the family tuned on the literal measure and " + _LITERAL
              + "; a statement about the family is counted only if it is well scaled (E < 0.03)",
    "Fig. 7, near the limit": "counted only where the family is well scaled by the project's own "
                              "WELL_SCALED (E < 0.03); under both measures it is not (see the "
                              "table's notes), so its statements are reported, not counted",
    ("Fig. 5", "After scaling, the deceleration phases line up very well; the differences are "
               "mainly in the acceleration phase."): _LITERAL,
    ("Fig. 5", "As the pulse height decreases, the rising edge rotates counterclockwise about the "
               "reference's."):
        "'counterclockwise' defined on Fig. 5's axes: a rising edge turned counterclockwise gets "
        "steeper; before, 'flatter' was read as counterclockwise",
    _BEST: _LITERAL + "; an edge optimum is no longer 'partly'",
    ("Fig. 5", "Of the pulse heights drawn, 0.3 scales best with the reference."):
        "split from the Fig. 5 optimum claim (the caption's statement on the four heights drawn), "
        + _LITERAL,
    ("Fig. 2", "The final overshoot of the equilibrium trajectory is small (Sect. 5)."):
        "an overshoot beyond Fig. 2A's axis is not confirmed (before: partly up to twice the axis)",
    _VISCOSITY: "split: the velocity asymmetry and the torque imbalance are two claims, each tried "
                "on three movements (before: the reference only)",
    ("Fig. 2", "The imbalance of the accelerating and braking torques arises from the joint "
               "viscosity (Sect. 4.1)."): "split from the viscosity claim (Sect. 4.1's sentence)",
    ("Fig. 2", "The torque that accelerates the joint is much larger than the torque that brakes "
               "it."): "split from a compound claim",
    ("Fig. 2", "A greater agonist input starts the movement, a smaller antagonist input stops "
               "it."): "split from a compound claim",
    ("Fig. 2", "The equilibrium trajectory leads the joint, then lags behind it ('N' shape)."):
        "split from a compound claim; the lead must come before the lag",
    ("Fig. 2", "The equilibrium trajectory overshoots the final position at the end of the "
               "movement."): "split from a compound claim",
}


def previous_verdict(key):
    """The verdict before the change of the claim ``key`` (of the claim it was split from)."""
    return PREVIOUS.get(SPLIT_FROM.get(key, key))


def reason(key):
    """Why the grading of claim ``key`` changed ("" if its measure did not)."""
    return WHY.get(key) or WHY.get(key[0], "")


def changes(found):
    """[(claim, verdict before, why)] of the claims whose measure or verdict changed."""
    rows = []
    for claim in found:
        before = previous_verdict(claim.key)
        why = reason(claim.key)
        if why or before != claim.verdict:
            rows.append((claim, before, why or "same measure; the numbers moved"))
    return rows
