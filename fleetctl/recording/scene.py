"""Foxglove well-known messages built from fleet data (foxglove-sdk's classes).

Planar poses become 3-D ones on z = 0 with a yaw quaternion; the world's
road edges and obstacles become line primitives, each vehicle's footprint a
box (length x width, or width x width for a disc footprint).
"""

from __future__ import annotations

import math
from typing import Iterable, Sequence

import foxglove.messages as fm

from fleetctl.recording.channels import WORLD_FRAME, vehicle_frame

FOOTPRINT_HEIGHT_M = 0.5
_WALL = fm.Color(r=0.1, g=0.1, b=0.1, a=1.0)
_OBSTACLE = fm.Color(r=0.8, g=0.3, b=0.1, a=1.0)
_VEHICLE = fm.Color(r=0.2, g=0.5, b=0.9, a=0.7)
_LEADER = fm.Color(r=0.9, g=0.7, b=0.1, a=0.8)


def timestamp(t_s: float) -> fm.Timestamp:
    t_s = max(0.0, t_s) if math.isfinite(t_s) else 0.0
    sec = int(t_s)
    return fm.Timestamp(sec=sec, nsec=min(999_999_999, int(round((t_s - sec) * 1e9))))


def _yaw(theta: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(theta / 2.0), w=math.cos(theta / 2.0))


def _pose(x: float, y: float, theta: float, z: float = 0.0) -> fm.Pose:
    return fm.Pose(position=fm.Vector3(x=x, y=y, z=z), orientation=_yaw(theta))


def frame_transform(i: int, stamp_s: float, x: float, y: float, theta: float) -> fm.FrameTransform:
    return fm.FrameTransform(timestamp=timestamp(stamp_s), parent_frame_id=WORLD_FRAME, child_frame_id=vehicle_frame(i),
                             translation=fm.Vector3(x=x, y=y, z=0.0), rotation=_yaw(theta))


def pose_in_frame(stamp_s: float, x: float, y: float, theta: float) -> fm.PoseInFrame:
    return fm.PoseInFrame(timestamp=timestamp(stamp_s), frame_id=WORLD_FRAME, pose=_pose(x, y, theta))


def laser_scan(i: int, stamp_s: float, first_bearing: float, increment: float, ranges: Sequence[float]) -> fm.LaserScan:
    """A scan in the vehicle's frame; NaN (no return) stays NaN, which Foxglove leaves undrawn."""
    end = first_bearing + increment * max(0, len(ranges) - 1)
    return fm.LaserScan(timestamp=timestamp(stamp_s), frame_id=vehicle_frame(i), pose=_pose(0.0, 0.0, 0.0),
                        start_angle=first_bearing, end_angle=end, ranges=[float(r) for r in ranges], intensities=[])


def _line(points: Iterable[Sequence[float]], closed: bool, color: fm.Color) -> fm.LinePrimitive:
    kind = fm.LinePrimitiveLineType.LineLoop if closed else fm.LinePrimitiveLineType.LineStrip
    return fm.LinePrimitive(type=kind, pose=_pose(0.0, 0.0, 0.0), thickness=0.15, scale_invariant=False,
                            points=[fm.Point3(x=float(p[0]), y=float(p[1]), z=0.0) for p in points], color=color)


def world_scene(world, stamp_s: float) -> fm.SceneUpdate:
    """The road edges and obstacles of a :class:`~sim_backend.world.WorldSpec`-shaped world."""
    lines = [_line(b.points, False, _WALL) for b in world.boundaries] + [_line(o.points, True, _OBSTACLE) for o in world.obstacles]
    entity = fm.SceneEntity(timestamp=timestamp(stamp_s), frame_id=WORLD_FRAME, id="world", lines=lines)
    return fm.SceneUpdate(entities=[entity])


def footprints(poses: Sequence[Sequence[float]], leads: Sequence[bool], length_m: float, width_m: float, stamp_s: float) -> fm.SceneUpdate:
    """One box per vehicle at ``poses`` (world frame, NaN rows skipped); leaders coloured apart."""
    size = fm.Vector3(x=length_m, y=width_m, z=FOOTPRINT_HEIGHT_M)
    entities = []
    for i, (p, lead) in enumerate(zip(poses, leads)):
        x, y, th = (float(v) for v in p[:3])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(th)):
            continue
        cube = fm.CubePrimitive(pose=_pose(x, y, th, FOOTPRINT_HEIGHT_M / 2.0), size=size, color=_LEADER if lead else _VEHICLE)
        text = fm.TextPrimitive(pose=_pose(x, y, 0.0, FOOTPRINT_HEIGHT_M + 0.5), billboard=True, font_size=14.0,
                                scale_invariant=True, color=_WALL, text=str(i))
        entities.append(fm.SceneEntity(timestamp=timestamp(stamp_s), frame_id=WORLD_FRAME, id=f"vehicle_{i}", cubes=[cube], texts=[text]))
    return fm.SceneUpdate(entities=entities)
