"""Arms from URDF files: any URDF arm (`from_urdf`) and the shipped arms of example-robot-data
(`catalog`, `load_robot`, `bimanual`), each reduced to its joints by Pinocchio
(`pin.buildReducedModel`) and built as a bench.world.robots.Arm."""

from __future__ import annotations

import os
import re
import sys
import tempfile
from collections.abc import Sequence
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin

from bench.world import models as robot_models
from bench.world.robots import Arm, some_frames


def _parse_urdf(path: Path) -> pin.Model:
    """Pinocchio's URDF parser with urdfdom's stderr report caught and folded into one line."""
    failure, report = None, ""
    with tempfile.TemporaryFile() as err:
        sys.stderr.flush()
        saved = os.dup(2)
        os.dup2(err.fileno(), 2)
        try:
            model = pin.buildModelFromUrdf(str(path))
        except (RuntimeError, ValueError) as exc:
            failure = exc
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        err.seek(0)
        report = err.read().decode(errors="replace")
    if failure is None:
        return model
    cause = re.search(r"Error:\s*(.+)", report)
    reason = cause.group(1).strip() if cause else str(failure).strip()
    raise ValueError(f"could not parse URDF {str(path)!r}: {reason}")


def _arm_model(model: pin.Model, tip_frame: str, joints: Sequence[str] | None,
               reference: np.ndarray | None) -> pin.Model:
    """The model reduced to the arm's joints; every other joint locked at `reference`
    (default: the neutral configuration). joints=None keeps the chain that carries tip_frame."""
    if not model.existFrame(tip_frame):
        raise ValueError(f"unknown end-effector frame {tip_frame!r}; the model has "
                         f"{some_frames(model)}.")
    if joints is None:
        chain = model.supports[model.frames[model.getFrameId(tip_frame)].parentJoint]
        keep = [int(j) for j in chain if j > 0]
    else:
        unknown = [j for j in joints if not model.existJointName(j)]
        if unknown:
            raise ValueError(f"unknown joint(s) {', '.join(map(repr, unknown))}; the model has "
                             f"{', '.join(model.names[1:])}.")
        keep = [int(model.getJointId(j)) for j in joints]
    lock = [j for j in range(1, model.njoints) if j not in keep]
    if not lock:
        return model
    q_ref = pin.neutral(model) if reference is None else np.asarray(reference, dtype=float)
    return pin.buildReducedModel(model, lock, q_ref)


def from_urdf(path: str | Path, tip_frame: str, base=(0.0, 0.0, 0.0), name: str | None = None,
              joints: Sequence[str] | None = None, nominal: Sequence[float] | None = None) -> Arm:
    """Any URDF arm of 1-DoF joints through Pinocchio's parser; tip_frame names the end-effector
    (a link or joint name of the URDF). Joint position and velocity limits come from the URDF.

    joints: the arm's joints (chain order); every other joint (fingers, a second arm, a head) is
    locked at its neutral value. Default: the joints of the chain from the root to tip_frame.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"URDF file {str(path)!r} does not exist; give the path of a .urdf file.")
    model = _arm_model(_parse_urdf(path), tip_frame, joints, None)
    return Arm(model, tip_frame, base=base, name=name or model.name or path.stem, nominal=nominal)


@cache
def _shipped(name: str) -> tuple[pin.Model, np.ndarray]:
    """The reduced Pinocchio model of a catalog arm and its nominal pose (parsed once)."""
    spec = robot_models.spec(name)
    root = robot_models.robots_dir()
    full = _parse_urdf(root / spec.urdf)
    reference = pin.neutral(full)
    if spec.srdf is not None:
        pin.loadReferenceConfigurations(full, str(root / spec.srdf), False)
        reference = np.array(full.referenceConfigurations[spec.state])
    model = _arm_model(full, spec.frame, spec.joints, reference)
    if spec.nominal is not None:
        nominal = np.array(spec.nominal, dtype=float)
    else:  # the SRDF state, read at the arm's joints
        nominal = np.array([reference[full.idx_qs[full.getJointId(j)]] for j in spec.joints])
    return model, nominal


def load_robot(name: str, base=(0.0, 0.0, 0.0)) -> Arm:
    """A catalog arm (see `catalog()`) as an Arm with its base at `base` in the world.

    The model is the URDF reduced to the arm's joints (`pin.buildReducedModel`); the other joints
    are locked at the SRDF state or at neutral. The two arms of a bimanual robot given the same
    base stand on one torso (`bimanual`).
    """
    model, nominal = _shipped(name)
    return Arm(model, robot_models.ROBOTS[name].frame, base=base, name=name, nominal=nominal)


def bimanual(name: str, base=(0.0, 0.0, 0.0)) -> tuple[Arm, Arm]:
    """The (left, right) arms of a bimanual robot of `robot_models.BIMANUAL`, on one torso."""
    if name not in robot_models.BIMANUAL:
        raise ValueError(f"unknown bimanual robot {name!r}; choose one of "
                         f"{', '.join(robot_models.BIMANUAL)}.")
    left, right = robot_models.BIMANUAL[name]
    return load_robot(left, base), load_robot(right, base)


def catalog() -> list[dict]:
    """One row per catalog arm: name, robot, joints m, end-effector frame, joint-angle limits
    theta_minus/theta_plus (rad), joint-speed limits eta (rad/s) and the URDF file."""
    rows = []
    for name, spec in robot_models.ROBOTS.items():
        arm = load_robot(name)
        rows.append(dict(name=name, robot=spec.robot, joints=arm.m, frame=spec.frame,
                         lower=tuple(arm.lower_limits.tolist()),
                         upper=tuple(arm.upper_limits.tolist()),
                         velocity=tuple(arm.velocity_limits.tolist()), urdf=spec.urdf))
    return rows
