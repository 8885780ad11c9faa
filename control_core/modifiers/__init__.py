"""Modifiers: each one behaviour that adjusts the tasks or the tick's model from what the tick sees.

Each is a small class with its settings (control_core.tuning) and its state, and one `update` a tick that
takes plain arrays and numbers and returns what the core applies, so each is tested on its own with
synthetic inputs (tests/test_modifiers.py), without the model or the simulator:
- tilt.TiltCompensation: the terrain's tilt rate for the COM task's damping;
- force_feedforward.ForceFeedforward: the operator's estimated pull, put into the tick's model;
- lead.LeadAdmittance: the base's velocity goal toward the pull;
- parking.Parking: a base that stood still is held where it stopped;
- arm_shaping.ArmShaping: after enabling, the arm is shaped to the nominal posture before the hand task joins.
"""
