"""Human dances: the internal skeleton (:class:`HumanMotion`) and loaders for Tang 2018 and BVH."""

from __future__ import annotations

from pathlib import Path

from choreo.errors import MotionError
from choreo.human.skeleton import FPS, JOINTS, SEGMENTS, HumanMotion

__all__ = ["FPS", "JOINTS", "SEGMENTS", "HumanMotion", "load_motion"]


def load_motion(path: Path, joint_map: Path | None = None, audio: Path | None = None) -> HumanMotion:
    """Load a human dance: a Tang 2018 ``DANCE_*`` folder or a ``.bvh`` file.

    ``joint_map`` (BVH only) is a TOML file mapping human joints to BVH joint names;
    ``audio`` overrides the music that goes with the motion.
    """
    from choreo.human.bvh import load_bvh
    from choreo.human.tang import is_tang_folder, load_tang

    path = Path(path)
    if not path.exists():
        raise MotionError(f"{path} does not exist; give a Tang 2018 DANCE_* folder or a .bvh file")
    if path.is_dir():
        if not is_tang_folder(path):
            raise MotionError(f"{path} has no skeletons.json; give a Tang 2018 DANCE_* folder or a .bvh file")
        if joint_map is not None:
            raise MotionError("--joint-map applies to BVH files only; drop it for a Tang 2018 folder")
        motion = load_tang(path)
    elif path.suffix.lower() == ".bvh":
        motion = load_bvh(path, joint_map=joint_map)
    else:
        raise MotionError(f"{path}: unknown motion format '{path.suffix}'; give a Tang 2018 DANCE_* folder or a .bvh file")
    if audio is not None:
        if not Path(audio).is_file():
            raise MotionError(f"audio file {audio} does not exist")
        motion = HumanMotion(motion.positions, motion.start_s, Path(audio), motion.source, motion.estimated,
                             motion.metadata)
    return motion
