"""Writes models/mjcf/ from dreamer_parameters.toml: `python -m models.build`.

The generated files are committed so that any MuJoCo tool can open them; a
test regenerates them in memory and fails if they are stale.
"""

from __future__ import annotations

import sys
from pathlib import Path

from models.mjcf_builder import build_robot, to_text
from models.parameters import DEFAULT_PARAMETERS, load_parameters
from models.paths import MJCF_DIR, ROBOT_FILES, scene_file
from models.terrain import TERRAINS, build_scene


def generated_files(parameters: Path = DEFAULT_PARAMETERS) -> dict[str, str]:
    """File name -> MJCF text, for every file in models/mjcf/."""
    p = load_parameters(parameters)
    files = {name: to_text(build_robot(p, variant)) for variant, name in ROBOT_FILES.items()}
    for terrain in TERRAINS.values():
        files[scene_file(terrain.name)] = to_text(build_scene(ROBOT_FILES["rollers"], terrain, p.contact.friction))
    return files


def main() -> int:
    """Write every generated file into models/mjcf/; exit status 0."""
    MJCF_DIR.mkdir(exist_ok=True)
    for name, text in generated_files().items():
        (MJCF_DIR / name).write_text(text)
        print(f"wrote {MJCF_DIR / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
