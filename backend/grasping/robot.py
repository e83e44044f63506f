"""The robots: a Franka Panda from pybullet_data with its parallel gripper, and a floating copy of the same
hand and fingers (no arm, moved by a constraint) for fast tests.

Both expose the same interface in the `panda_hand` frame (z = approach, fingers move along +-y, pads
`GripperGeometry.hand_to_grasp` = 0.103 m ahead of the hand origin): `command(pos, quat)` sets where the hand
should be for the next physics step, `set_width` / `grip` drive the fingers, `links()` lists the bodies and
links whose contacts count as the robot's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pybullet as pb
import pybullet_data

from backend.grasping.scene import SimWorld, matrix_to_pose, pose_to_matrix

__all__ = ["Robot", "PandaRobot", "FloatingGripper", "make_robot", "PANDA_DIR"]

PANDA_DIR = Path(pybullet_data.getDataPath()) / "franka_panda"
_HAND_MESH = PANDA_DIR / "meshes" / "collision" / "hand.obj"
_FINGER_MESH = PANDA_DIR / "meshes" / "collision" / "finger.obj"
_FINGER_Z = 0.0584  # finger joint origin ahead of the hand frame (panda.urdf)
_PANDA_HOME = [0.0, -0.5, 0.0, -2.2, 0.0, 1.7, 0.785]
_JOINT_LOWER = [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973]
_JOINT_UPPER = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973]


class Robot:
    """Common interface; subclasses set `body`, `fingers` (two joint indices) and implement hand motion."""

    body: int
    fingers: tuple[int, int]
    hand_link: int

    def __init__(self, world: SimWorld, *, finger_friction: float) -> None:
        self.world = world
        self.client = world.client
        self._finger_friction = finger_friction

    def _setup_fingers(self) -> None:
        for j in self.fingers:
            self.client.changeDynamics(self.body, j, lateralFriction=self._finger_friction, spinningFriction=0.1,
                                       frictionAnchor=True)

    def hand_pose(self) -> np.ndarray:
        """4x4 world pose of the `panda_hand` frame."""
        if self.hand_link < 0:
            pos, quat = self.client.getBasePositionAndOrientation(self.body)
        else:
            st = self.client.getLinkState(self.body, self.hand_link, computeForwardKinematics=True)
            pos, quat = st[4], st[5]
        return pose_to_matrix(pos, quat)

    def command(self, pos, quat) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def reset_hand(self, pos, quat) -> None:  # pragma: no cover - abstract
        """Teleport the hand (before anything moves: no physics in between)."""
        raise NotImplementedError

    def set_width(self, width: float, *, force: float = 40.0) -> None:
        """Drive the fingers towards an opening of `width` metres (both pads), position control."""
        q = float(np.clip(width / 2.0, 0.0, 0.04))
        for j in self.fingers:
            self.client.setJointMotorControl2(self.body, j, pb.POSITION_CONTROL, targetPosition=q, force=force,
                                              maxVelocity=0.2)

    def grip(self, *, force: float) -> None:
        """Close both fingers towards zero opening with at most `force` newtons each (they stop on the object
        and squeeze it with that force)."""
        for j in self.fingers:
            self.client.setJointMotorControl2(self.body, j, pb.POSITION_CONTROL, targetPosition=0.0, force=force,
                                              maxVelocity=0.1)

    def width(self) -> float:
        """Current opening between the pads (m)."""
        return float(sum(self.client.getJointState(self.body, j)[0] for j in self.fingers))

    def finger_pose(self, k: int) -> np.ndarray:
        st = self.client.getLinkState(self.body, self.fingers[k], computeForwardKinematics=True)
        return pose_to_matrix(st[4], st[5])

    def links(self) -> list[tuple[int, int]]:
        """(body, link) of every robot part whose contacts matter; link -1 is the base."""
        return [(self.body, j) for j in range(-1, self.client.getNumJoints(self.body))]


class FloatingGripper(Robot):
    """The Panda hand and fingers (same collision meshes, masses and finger joints) with no arm: a fixed
    constraint to the world carries the hand wherever it is commanded."""

    def __init__(self, world: SimWorld, *, home: np.ndarray, finger_friction: float = 1.0) -> None:
        super().__init__(world, finger_friction=finger_friction)
        c = self.client
        hand = c.createCollisionShape(pb.GEOM_MESH, fileName=str(_HAND_MESH))
        finger = c.createCollisionShape(pb.GEOM_MESH, fileName=str(_FINGER_MESH))
        finger_r = c.createCollisionShape(pb.GEOM_MESH, fileName=str(_FINGER_MESH),
                                          collisionFrameOrientation=pb.getQuaternionFromEuler([0, 0, np.pi]))
        pos, quat = home[:3, 3].tolist(), _quat(home)
        self.body = c.createMultiBody(
            baseMass=0.81, baseCollisionShapeIndex=hand, basePosition=pos, baseOrientation=quat,
            linkMasses=[0.1, 0.1], linkCollisionShapeIndices=[finger, finger_r], linkVisualShapeIndices=[-1, -1],
            linkPositions=[[0, 0, _FINGER_Z]] * 2, linkOrientations=[[0, 0, 0, 1]] * 2,
            linkInertialFramePositions=[[0, 0.01, 0.02], [0, -0.01, 0.02]], linkInertialFrameOrientations=[[0, 0, 0, 1]] * 2,
            linkParentIndices=[0, 0], linkJointTypes=[pb.JOINT_PRISMATIC] * 2, linkJointAxis=[[0, 1, 0], [0, -1, 0]],
        )
        self.fingers = (0, 1)
        self.hand_link = -1
        self._setup_fingers()
        self.constraint = c.createConstraint(self.body, -1, -1, -1, pb.JOINT_FIXED, [0, 0, 0], [0, 0, 0], pos,
                                             childFrameOrientation=quat)
        c.changeConstraint(self.constraint, pos, quat, maxForce=800.0)
        for j in self.fingers:
            c.resetJointState(self.body, j, 0.04)
        self.set_width(0.08)

    def command(self, pos, quat) -> None:
        self.client.changeConstraint(self.constraint, list(map(float, pos)), list(map(float, quat)), maxForce=800.0)

    def reset_hand(self, pos, quat) -> None:
        self.client.resetBasePositionAndOrientation(self.body, list(map(float, pos)), list(map(float, quat)))
        self.command(pos, quat)


class PandaRobot(Robot):
    """The Franka Panda arm of pybullet_data (fixed base, 7 joints under position control) with its hand;
    the hand is moved by inverse kinematics of the `panda_hand` link."""

    def __init__(self, world: SimWorld, *, base: np.ndarray, finger_friction: float = 1.0) -> None:
        super().__init__(world, finger_friction=finger_friction)
        c = self.client
        self.body = c.loadURDF(str(PANDA_DIR / "panda.urdf"), basePosition=list(map(float, base)),
                               useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE)
        self.arm = list(range(7))
        self.fingers = (9, 10)
        self.hand_link = 8
        self._setup_fingers()
        for j, q in zip(self.arm, _PANDA_HOME):
            c.resetJointState(self.body, j, q)
        for j in self.fingers:
            c.resetJointState(self.body, j, 0.04)
        self._q = list(_PANDA_HOME)
        self._drive(self._q)
        self.set_width(0.08)

    def _ik(self, pos, quat) -> list[float]:
        q = self.client.calculateInverseKinematics(
            self.body, self.hand_link, list(map(float, pos)), list(map(float, quat)),
            lowerLimits=_JOINT_LOWER, upperLimits=_JOINT_UPPER,
            jointRanges=[u - l for l, u in zip(_JOINT_LOWER, _JOINT_UPPER)], restPoses=_PANDA_HOME,
            maxNumIterations=60, residualThreshold=1e-4)
        return list(q[:7])

    def _drive(self, q: list[float]) -> None:
        self.client.setJointMotorControlArray(self.body, self.arm, pb.POSITION_CONTROL, targetPositions=q,
                                              forces=[87.0] * 4 + [12.0] * 3, positionGains=[0.1] * 7)

    def command(self, pos, quat) -> None:
        self._q = self._ik(pos, quat)
        self._drive(self._q)

    def reset_hand(self, pos, quat) -> None:
        for _ in range(3):  # IK from the current state converges in a few resets
            q = self._ik(pos, quat)
            for j, v in zip(self.arm, q):
                self.client.resetJointState(self.body, j, v)
        self._q = q
        self._drive(q)


def _quat(m: np.ndarray) -> list[float]:
    return matrix_to_pose(m)[1]


def make_robot(kind: str, world: SimWorld, *, base: np.ndarray, home: np.ndarray, finger_friction: float) -> Robot:
    """A robot of `kind` ("panda": arm based at `base` float[3]; "floating": hand at `home` 4x4) in `world`,
    with its hand at `home`."""
    if kind == "floating":
        return FloatingGripper(world, home=home, finger_friction=finger_friction)
    if kind == "panda":
        robot = PandaRobot(world, base=base, finger_friction=finger_friction)
        robot.reset_hand(home[:3, 3], _quat(home))
        return robot
    raise ValueError(f"unknown robot kind {kind!r}; use 'panda' or 'floating'")
