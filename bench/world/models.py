"""Real arms from the example-robot-data package: where its URDFs lie and one spec per arm.

The package (a cmeel wheel) installs the URDF/SRDF files under
`<site-packages>/cmeel.prefix/share/example-robot-data/robots`; nothing is fetched at run time
and only the kinematics are parsed (no meshes are read). This module holds data only; the
`Arm` objects are built by `bench.world.urdf.load_robot`.
"""

from __future__ import annotations

import importlib.metadata
from dataclasses import dataclass
from functools import cache
from pathlib import Path

DISTRIBUTION = "example-robot-data"
_ROBOTS_DIR = "cmeel.prefix/share/example-robot-data/robots"


@dataclass(frozen=True)
class RobotSpec:
    """One arm of a shipped robot.

    Attributes:
        name: the catalog name (`load_robot(name)`).
        robot: the physical robot.
        urdf: the URDF's path under the package's robots/ folder.
        frame: the end-effector frame (a URDF link).
        joints: the arm's joints in chain order; every other joint of the URDF is locked.
        srdf, state: an SRDF and its named configuration: the values of the locked joints, and
            the arm's nominal pose unless `nominal` is given (None: locked joints at neutral).
        nominal: the arm's nominal pose (rad), the start of the inverse kinematics.
        torso: for one arm of a bimanual robot, the robot's name in BIMANUAL.
    """

    name: str
    robot: str
    urdf: str
    frame: str
    joints: tuple[str, ...]
    srdf: str | None = None
    state: str | None = None
    nominal: tuple[float, ...] | None = None
    torso: str | None = None


def _baxter(side: str) -> RobotSpec:
    # Bent, untucked pose: shoulder down, elbow and wrist bent, gripper in front of the torso.
    return RobotSpec(
        f"baxter_{side}", "Rethink Baxter, one arm of two on a fixed torso",
        "baxter_description/urdf/baxter.urdf", f"{side}_gripper",
        tuple(f"{side}_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")),
        nominal=(0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0), torso="baxter")


#: Talos left arm: elbow bent, hand in front of the chest (the SRDF's half_sitting hangs the
#: arms down beside the body, near a singularity).
_TALOS_LEFT = (0.1, 0.5, -0.4, -1.9, -1.4, -0.6, 0.4)
#: Joint axes z, x, z, y, z, x, y: the mirror image in the sagittal plane negates the x and z turns.
_TALOS_MIRROR = (-1.0, -1.0, -1.0, 1.0, -1.0, -1.0, 1.0)


def _talos(side: str) -> RobotSpec:
    sign = (1.0,) * 7 if side == "left" else _TALOS_MIRROR
    return RobotSpec(
        f"talos_{side}", "PAL Talos humanoid, one arm of two (torso, head, legs locked)",
        "talos_data/robots/talos_reduced.urdf", f"gripper_{side}_base_link",
        tuple(f"arm_{side}_{i}_joint" for i in range(1, 8)),
        srdf="talos_data/srdf/talos.srdf", state="half_sitting",
        nominal=tuple(s * q for s, q in zip(sign, _TALOS_LEFT, strict=True)), torso="talos")


#: The shipped arms, by catalog name.
ROBOTS: dict[str, RobotSpec] = {s.name: s for s in (
    RobotSpec("panda", "Franka Emika Panda", "panda_description/urdf/panda.urdf",
              "panda_hand_tcp", tuple(f"panda_joint{i}" for i in range(1, 8)),
              srdf="panda_description/srdf/panda.srdf", state="default"),
    # Elbow up, wrist 2 turned so the tool points down: the usual UR ready pose.
    RobotSpec("ur5", "Universal Robots UR5", "ur_description/urdf/ur5_robot.urdf", "tool0",
              ("shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
               "wrist_2_joint", "wrist_3_joint"),
              nominal=(0.0, -1.2, 1.6, -1.97, -1.5708, 0.0)),
    # The SRDF's "home" is the straight, singular arm; this one bends joints 2, 4 and 6.
    RobotSpec("xarm7", "UFactory xArm 7", "xarm_description/urdf/xarm7.urdf", "link_eef",
              tuple(f"joint{i}" for i in range(1, 8)),
              nominal=(0.0, 0.3, 0.0, 1.0, 0.0, 0.7, 0.0)),
    _baxter("left"), _baxter("right"), _talos("left"), _talos("right"),
)}

#: Bimanual robots: their two arms (left, right) on one torso.
BIMANUAL: dict[str, tuple[str, str]] = {
    "baxter": ("baxter_left", "baxter_right"),
    "talos": ("talos_left", "talos_right"),
}


@cache
def robots_dir() -> Path:
    """The package's robots/ folder; a ValueError sentence if the package is not installed."""
    try:
        dist = importlib.metadata.distribution(DISTRIBUTION)
    except importlib.metadata.PackageNotFoundError:
        raise ValueError(
            f"the robot models need the Python package {DISTRIBUTION!r}; install it with "
            f"`pip install {DISTRIBUTION}` (it ships the URDF files)."
        ) from None
    root = Path(str(dist.locate_file(_ROBOTS_DIR)))
    if not root.is_dir():
        raise ValueError(f"{DISTRIBUTION} {dist.version} has no folder {str(root)!r}; "
                         f"reinstall it (`pip install --force-reinstall {DISTRIBUTION}`).")
    return root


def spec(name: str) -> RobotSpec:
    """The spec of a catalog name; a ValueError sentence listing the known names otherwise."""
    try:
        return ROBOTS[name]
    except (KeyError, TypeError):
        raise ValueError(
            f"unknown robot {name!r}; choose one of {', '.join(ROBOTS)} "
            f"(bimanual: {', '.join(BIMANUAL)})."
        ) from None
