"""Per-muscle electrical stimulation (FES) of a program, ROS-free, in three rooms along its seams:

* :mod:`.calibration`: the stimulator's channels, recruitment curves and their inverse, the
  calibration file, plausible physical ranges;
* :mod:`.design`: the pulse schedule of a program (the drives each pulse must realise: period
  means, or ``matched`` with CasADi's exact Jacobians) and the channel values;
* :mod:`.stimulator`: the stimulator's safety logic (arm, start, hold, ramps, stops, refusals);
* :mod:`.hold`: the stimulated hold balanced on the measured joint angle.

The public names are re-exported here (``from elbow_motor_program.core.outputs.stimulation import
Stimulator``).
"""

from elbow_motor_program.core.outputs.stimulation.calibration import (
    CHANNEL_UNITS,
    MODULATIONS,
    MUSCLES,
    PHYSICAL_LIMITS,
    SHAPES,
    Calibration,
    ChannelCalibration,
    calibration_from_dict,
    calibration_to_dict,
    load_calibration,
    with_overrides,
)
from elbow_motor_program.core.outputs.stimulation.design import (
    DESIGN_BLOCK,
    DESIGN_LOOKAHEAD,
    DESIGN_SUBSTEPS,
    DESIGN_VELOCITY_WEIGHT,
    DESIGN_WEIGHT,
    DRIVE_DESIGNS,
    MEAN_POINTS,
    StimulationSchedule,
    matched_drives,
    program_drives,
    pulse_outputs,
    stimulation_schedule,
)
from elbow_motor_program.core.outputs.stimulation.hold import StimulatedHold, StimulatedHoldGains
from elbow_motor_program.core.outputs.stimulation.stimulator import (
    OPTION_RANGES,
    Pulse,
    StimulationOptions,
    Stimulator,
)

__all__ = [
    "CHANNEL_UNITS", "MODULATIONS", "MUSCLES", "PHYSICAL_LIMITS", "SHAPES", "Calibration",
    "ChannelCalibration", "calibration_from_dict", "calibration_to_dict", "load_calibration",
    "with_overrides", "DESIGN_BLOCK", "DESIGN_LOOKAHEAD", "DESIGN_SUBSTEPS",
    "DESIGN_VELOCITY_WEIGHT", "DESIGN_WEIGHT", "DRIVE_DESIGNS", "MEAN_POINTS",
    "StimulationSchedule", "matched_drives", "program_drives", "pulse_outputs",
    "stimulation_schedule", "StimulatedHold", "StimulatedHoldGains", "OPTION_RANGES", "Pulse",
    "StimulationOptions", "Stimulator",
]
