"""Execute one planned grasp with a robot in the simulator and judge the outcome.

Sequence: open the fingers, move the hand to a pre-grasp 10 cm back along the approach, descend to the grasp,
close with a constant force, lift `lift_height` straight up, hold `hold_s` seconds. During approach, descent
and closing every contact of the robot with a non-target object is a collision; during lift and hold the
target's position in the hand frame is tracked, and a drift above `slip_threshold` is a slip. Every physics
step counts against the world's step budget (`StepLimitReached` ends the attempt).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from backend.grasping.config import TrialConfig
from backend.grasping.planner import Grasp, GripperGeometry
from backend.grasping.robot import Robot
from backend.grasping.scene import SimWorld, matrix_to_pose

__all__ = ["Execution", "execute_grasp", "move_hand", "hand_target", "retreat"]


@dataclass
class Execution:
    """What happened when one grasp was tried.

    outcome: "success" | "missed" (closed on nothing) | "dropped" (lost during lift/hold) | "not_lifted".
    """

    outcome: str
    collision: bool
    slip: bool
    max_slip: float  # largest drift of the target in the hand frame during lift/hold (m)
    lifted: float  # final height of the target above where it rested (m)
    closed_width: float  # finger opening after closing (m)
    steps: int  # physics steps used
    touched: list[int] = field(default_factory=list)  # instance ids of non-target objects the robot touched
    finger_on_target: float = 0.0  # share of the fingers' contact points on the target once closed (0..1)

    def to_dict(self) -> dict:
        return {"outcome": self.outcome, "collision": self.collision, "slip": self.slip,
                "max_slip": round(self.max_slip, 5), "lifted": round(self.lifted, 5),
                "closed_width": round(self.closed_width, 5), "steps": self.steps, "touched": self.touched,
                "finger_on_target": round(self.finger_on_target, 4)}


def hand_target(grasp: Grasp, *, reference: np.ndarray, gripper: GripperGeometry) -> np.ndarray:
    """4x4 world pose of the `panda_hand` frame that puts the pads at the grasp, choosing of the two
    symmetric jaw orientations the one nearer to `reference` (3x3, the current hand rotation)."""
    r = grasp.rotation.copy()
    flipped = r @ np.diag([-1.0, -1.0, 1.0])
    if np.trace(reference.T @ flipped) > np.trace(reference.T @ r):
        r = flipped
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = grasp.position - r[:, 2] * gripper.hand_to_grasp
    return m


def move_hand(world: SimWorld, robot: Robot, goal: np.ndarray, *, speed: float, settle_steps: int = 20) -> None:
    """Move the hand in a straight line (orientation slerped) to the 4x4 `goal` at `speed` m/s."""
    start = robot.hand_pose()
    dist = float(np.linalg.norm(goal[:3, 3] - start[:3, 3]))
    ang = float(np.arccos(np.clip((np.trace(start[:3, :3].T @ goal[:3, :3]) - 1) / 2, -1.0, 1.0)))
    n = max(2, int(np.ceil(max(dist / speed, ang / 1.5) / world.time_step)))
    q0 = trimesh.transformations.quaternion_from_matrix(start)
    q1 = trimesh.transformations.quaternion_from_matrix(goal)
    for i in range(1, n + 1):
        s = i / n
        s = s * s * (3 - 2 * s)  # smooth start and stop
        m = trimesh.transformations.quaternion_matrix(trimesh.transformations.quaternion_slerp(q0, q1, s))
        m[:3, 3] = (1 - s) * start[:3, 3] + s * goal[:3, 3]
        pos, quat = matrix_to_pose(m)
        robot.command(pos, quat)
        world.step()
    pos, quat = matrix_to_pose(goal)
    robot.command(pos, quat)
    world.step(settle_steps)


class _ContactMonitor:
    """Per step: which non-target objects / the target touch the robot."""

    def __init__(self, world: SimWorld, robot: Robot, target: int) -> None:
        self.world, self.robot, self.target = world, robot, target
        self.body_to_instance = {o.body: o.instance_id for o in world.objects}
        self.active = True
        self.touched: set[int] = set()

    def __call__(self) -> None:
        if not self.active:
            return
        for c in self.world.client.getContactPoints(bodyA=self.robot.body):
            iid = self.body_to_instance.get(c[2])
            if iid is not None and iid != self.target:
                self.touched.add(iid)


def _target_in_hand(world: SimWorld, robot: Robot, target: int) -> np.ndarray:
    hand = robot.hand_pose()
    return (np.linalg.inv(hand) @ np.r_[world.object_position(target), 1.0])[:3]


def _fingers_touch(world: SimWorld, robot: Robot, target: int) -> bool:
    body = world.by_instance[target].body
    return any(len(world.client.getContactPoints(bodyA=robot.body, bodyB=body, linkIndexA=j)) > 0 for j in robot.fingers)


def finger_contact_share(world: SimWorld, robot: Robot, target: int) -> float:
    """Share of the finger links' contact points that lie on the target (0 when the fingers touch nothing).

    A grasp planned on a mask that leaked onto a neighbour closes partly on the neighbour: this is where a
    better outline shows even when the lift still succeeds.
    """
    body = world.by_instance[target].body
    contacts = [c for j in robot.fingers for c in world.client.getContactPoints(bodyA=robot.body, linkIndexA=j)]
    return sum(c[2] == body for c in contacts) / len(contacts) if contacts else 0.0


def execute_grasp(world: SimWorld, robot: Robot, grasp: Grasp, target: int, cfg: TrialConfig, *,
                  gripper: GripperGeometry | None = None, pregrasp: float = 0.10) -> Execution:
    """Try `grasp` on instance `target`; the hand starts wherever it is (normally the home pose).

    Raises:
        StepLimitReached: the attempt ran out of physics steps (the caller records it).
    """
    g = gripper or GripperGeometry()
    steps0 = world.steps
    goal = hand_target(grasp, reference=robot.hand_pose()[:3, :3], gripper=g)
    pre = goal.copy()
    pre[:3, 3] -= goal[:3, 2] * pregrasp
    z_rest = float(world.object_position(target)[2])
    monitor = _ContactMonitor(world, robot, target)
    world.add_step_callback(monitor)
    try:
        robot.set_width(min(grasp.width + 0.03, g.max_width), force=cfg.gripper_force)
        move_hand(world, robot, pre, speed=0.4)
        move_hand(world, robot, goal, speed=0.1, settle_steps=10)
        robot.grip(force=cfg.gripper_force)
        last = robot.width()
        for _ in range(int(0.6 / world.time_step) // 12):  # close until the fingers stop moving
            world.step(12)
            w = robot.width()
            if abs(w - last) < 2e-4:
                break
            last = w
        world.step(int(0.2 / world.time_step))
        monitor.active = False
        closed = robot.width()
        collision = bool(monitor.touched)
        on_target = finger_contact_share(world, robot, target)
        if closed < 0.002 or not _fingers_touch(world, robot, target):
            return Execution("missed", collision, False, 0.0, float(world.object_position(target)[2]) - z_rest,
                             closed, world.steps - steps0, sorted(monitor.touched), on_target)
        rel0 = _target_in_hand(world, robot, target)
        max_slip = 0.0

        def track() -> None:
            nonlocal max_slip
            max_slip = max(max_slip, float(np.linalg.norm(_target_in_hand(world, robot, target) - rel0)))

        world.add_step_callback(track)
        try:
            top = robot.hand_pose()
            top[2, 3] += cfg.lift_height
            move_hand(world, robot, top, speed=0.1, settle_steps=0)
            world.step(int(round(cfg.hold_s / world.time_step)))
        finally:
            world.remove_step_callback(track)
        lifted = float(world.object_position(target)[2]) - z_rest
        held = _fingers_touch(world, robot, target)
        if lifted >= cfg.success_height and held:
            outcome = "success"
        elif lifted < 0.02 and held:
            outcome = "not_lifted"
        else:
            outcome = "dropped"
        return Execution(outcome, collision, max_slip > cfg.slip_threshold, max_slip, lifted, closed,
                         world.steps - steps0, sorted(monitor.touched), on_target)
    finally:
        world.remove_step_callback(monitor)


def retreat(world: SimWorld, robot: Robot, home: np.ndarray) -> None:
    """Open the hand, back off 10 cm up, return to `home` (4x4) and let the objects settle."""
    robot.set_width(0.08)
    world.step(int(0.3 / world.time_step))
    up = robot.hand_pose()
    up[2, 3] += 0.10
    move_hand(world, robot, up, speed=0.3, settle_steps=0)
    move_hand(world, robot, home, speed=0.5, settle_steps=0)
    world.settle(0.5)
