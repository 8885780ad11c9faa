"""Instructions per control step, under valgrind: `python benchmarks/control_instructions.py [--ticks N]`.

The same step as benchmarks/control_step.py (estimate plus the whole controller, on the
recorded feedback of the robot standing and then pushed by the hand), counted by
callgrind instead of timed, and Pinocchio's computeAllTerms on the same model counted
the same way (the floor). A count does not depend on what else the machine runs: on
these shared machines one configuration's median step time moved between 160 and 300
us within an hour, so a change of a few percent shows here and not in the timings.
Instructions are not time (a cache miss costs more than an add), so the timings stay
the measure that counts; this one tells whether a change did less work.
Needs valgrind on the PATH (Debian's `valgrind`). Takes a minute or two: the recording
runs under valgrind too, uncounted.
"""

from __future__ import annotations

import argparse
import functools
import re
import shutil
import subprocess
import sys
from pathlib import Path

# Only what runs inside functools.reduce is counted: each measured loop is one reduce call.
COUNTED = "functools_reduce"


def measure(what: str, ticks: int) -> None:
    """The child: record (uncounted), then run `ticks` steps (or floors) inside one reduce."""
    import numpy as np
    import pinocchio as pin

    sys.path.insert(0, str(Path(__file__).parent))
    from control_step import record_feedback

    from models.controller_model import build_controller_model

    cm = build_controller_model()
    frames, core = record_feedback(cm, ticks)
    if what == "step":
        functools.reduce(lambda _, fb: core.control(fb, core.estimate(fb)), frames, None)
    else:
        model, data = cm.model, cm.model.createData()
        q, v = cm.neutral(), np.zeros(cm.model.nv)
        functools.reduce(lambda _, __: pin.computeAllTerms(model, data, q, v), range(ticks), None)


def count(what: str, ticks: int) -> float:
    """Instructions per tick of the child's counted loop."""
    command = [
        "valgrind",
        "--tool=callgrind",
        f"--toggle-collect={COUNTED}",
        "--callgrind-out-file=/dev/null",
        sys.executable,
        __file__,
        "--child",
        what,
        "--ticks",
        str(ticks),
    ]
    done = subprocess.run(command, capture_output=True, text=True, check=False)
    found = re.search(r"Collected\s*:\s*(\d+)", done.stderr)
    if done.returncode != 0 or found is None:
        raise SystemExit(f"valgrind run failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    return int(found.group(1)) / ticks


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=1000)
    parser.add_argument("--child", choices=("step", "floor"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.ticks < 1:
        parser.error(f"--ticks {args.ticks}: must be at least 1")
    if args.child:
        measure(args.child, args.ticks)
        return
    if shutil.which("valgrind") is None:
        raise SystemExit("valgrind is not on the PATH (Debian: apt-get install valgrind)")
    step, floor = count("step", args.ticks), count("floor", args.ticks)
    print(f"control step (estimate + controller): {step:10.0f} instructions per tick (n={args.ticks})")
    print(f"pinocchio computeAllTerms (floor):    {floor:10.0f} instructions per tick")
    print(f"ratio step / floor:                   {step / floor:10.1f}")


if __name__ == "__main__":
    main()
