"""Where the generated MJCF files live (models/mjcf/, written by models.build)."""

from pathlib import Path

MJCF_DIR = Path(__file__).with_name("mjcf")
ROBOT_FILES = {"rollers": "dreamer.xml", "rigid": "dreamer_rigid.xml"}


def scene_file(name: str) -> str:
    """The MJCF file name of scene `name` in MJCF_DIR."""
    return f"scene_{name}.xml"
