"""Static transforms (`/tf_static`): where the LiDAR and the GNSS antenna sit on the robot."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from agrilog.errors import ConfigError


@dataclass(frozen=True)
class RigidTransform:
    """p_parent = rotation @ p_child + translation."""

    rotation: np.ndarray  # (3, 3)
    translation: np.ndarray  # (3,)

    @classmethod
    def identity(cls) -> RigidTransform:
        """No offset, no rotation."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_xyz_yaw(cls, xyz: tuple[float, float, float], yaw: float = 0.0) -> RigidTransform:
        """A mount given as a translation and a yaw (radians)."""
        return cls(Rotation.from_euler("z", yaw).as_matrix(), np.asarray(xyz, float))

    def compose(self, child: RigidTransform) -> RigidTransform:
        """Self ∘ child: maps the child's child frame into self's parent frame."""
        return RigidTransform(
            self.rotation @ child.rotation, self.rotation @ child.translation + self.translation
        )

    def inverse(self) -> RigidTransform:
        """The transform the other way round."""
        r = self.rotation.T
        return RigidTransform(r, -r @ self.translation)

    @property
    def yaw(self) -> float:
        """The turn about z (radians), as `from_xyz_yaw` takes it."""
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))

    def close_to(self, other: RigidTransform, metres: float = 0.01, degrees: float = 0.5) -> bool:
        """Whether `other` places a point within `metres` and turns it within `degrees`."""
        turn = Rotation.from_matrix(self.rotation.T @ other.rotation).magnitude()
        shift = float(np.linalg.norm(self.translation - other.translation))
        return shift <= metres and np.degrees(turn) <= degrees

    def as_dict(self) -> dict[str, list[float]]:
        """JSON form: translation and quaternion (x, y, z, w)."""
        return {
            "translation": [round(float(v), 6) for v in self.translation],
            "rotation_xyzw": [
                round(float(v), 9) for v in Rotation.from_matrix(self.rotation).as_quat()
            ],
        }


class TransformTree:
    """Parent/child static transforms; answers 'where is frame B in frame A'."""

    def __init__(self) -> None:
        self._parent: dict[str, tuple[str, RigidTransform]] = {}
        self.invalid: dict[str, str] = {}  # child frame: its parent, where the rotation was none

    def add_message(self, msg: Any) -> None:
        """Add every transform of a tf2_msgs/TFMessage."""
        for ts in msg.transforms:
            q = ts.transform.rotation
            t = ts.transform.translation
            quat = np.array([q.x, q.y, q.z, q.w], float)
            if not np.isfinite(quat).all() or np.linalg.norm(quat) < 1e-9:
                self.invalid[clean_frame(ts.child_frame_id)] = clean_frame(ts.header.frame_id)
                continue
            self._parent[clean_frame(ts.child_frame_id)] = (
                clean_frame(ts.header.frame_id),
                RigidTransform(
                    Rotation.from_quat(quat).as_matrix(), np.array([t.x, t.y, t.z], float)
                ),
            )

    @property
    def frames(self) -> set[str]:
        """Every frame mentioned."""
        return set(self._parent) | {p for p, _ in self._parent.values()}

    def _to_root(self, frame: str) -> tuple[str, RigidTransform]:
        transform = RigidTransform.identity()
        seen = set()
        while frame in self._parent:
            if frame in seen:
                raise ConfigError(f"/tf_static has a loop through frame {frame!r}")
            seen.add(frame)
            parent, step = self._parent[frame]
            transform = step.compose(transform)
            frame = parent
        return frame, transform

    def broken_link(self, target: str, source: str) -> str | None:
        """Words for a transform on the way from `source` that the tf topic gave no rotation.

        A zero (or non-finite) quaternion is no rotation, so the transform is left out; the
        mount then reads as missing, which would hide that the log holds a wrong one.
        """
        target, frame = clean_frame(target), clean_frame(source)
        seen = set()
        while frame not in seen:
            seen.add(frame)
            if frame in self.invalid:
                return f"{self.invalid[frame]} <- {frame!r} has a zero or non-finite rotation"
            if frame == target or frame not in self._parent:
                return None
            frame = self._parent[frame][0]
        return None

    def lookup(self, target: str, source: str) -> RigidTransform | None:
        """Transform that maps points of `source` into `target`, or None if not connected."""
        target, source = clean_frame(target), clean_frame(source)
        root_t, t_to_root = self._to_root(target)
        root_s, s_to_root = self._to_root(source)
        if root_t != root_s:
            return None
        return t_to_root.inverse().compose(s_to_root)


def clean_frame(frame: str) -> str:
    """A frame id as the tree keys it: no surrounding blanks, no leading slash (ROS 1's)."""
    return frame.strip().lstrip("/")
