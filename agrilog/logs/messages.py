"""Build real ROS messages (rosbags typestore classes) for ROS 1 and ROS 2 alike.

The two typestores differ in small ways (ROS 1 headers carry `seq`); `MessageFactory` hides that
so the simulator and the export write the same content whatever the log format.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from agrilog.logs.layouts import DATATYPE_OF, LAYOUTS

CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"
FIX_TYPE = "sensor_msgs/msg/NavSatFix"
IMU_TYPE = "sensor_msgs/msg/Imu"
BOOL_TYPE = "std_msgs/msg/Bool"
TF_TYPE = "tf2_msgs/msg/TFMessage"


def point_dtype(layout: str) -> np.dtype:
    """The numpy structured dtype of a point layout (`agrilog.logs.layouts.LAYOUTS`)."""
    return LAYOUTS[layout].dtype()


@dataclass(frozen=True)
class MessageFactory:
    """Message constructors bound to one typestore (ROS 1 or ROS 2)."""

    typestore: Typestore
    ros_version: int

    @classmethod
    def for_ros(cls, ros_version: int) -> MessageFactory:
        """The factory of ROS 1 (Noetic) or ROS 2 (Humble) message classes."""
        store = get_typestore(Stores.ROS1_NOETIC if ros_version == 1 else Stores.ROS2_HUMBLE)
        if TF_TYPE not in store.types:  # the Noetic store ships without tf2_msgs
            store.register(
                get_types_from_msg("geometry_msgs/TransformStamped[] transforms", TF_TYPE)
            )
        return cls(store, ros_version)

    def _t(self, name: str) -> Any:
        return self.typestore.types[name]

    def header(self, stamp_ns: int, frame_id: str, seq: int = 0) -> Any:
        """A std_msgs/Header."""
        stamp = self._t("builtin_interfaces/msg/Time")(
            sec=int(stamp_ns // 10**9), nanosec=int(stamp_ns % 10**9)
        )
        if self.ros_version == 1:
            return self._t("std_msgs/msg/Header")(seq=seq, stamp=stamp, frame_id=frame_id)
        return self._t("std_msgs/msg/Header")(stamp=stamp, frame_id=frame_id)

    def cloud(
        self,
        stamp_ns: int,
        frame_id: str,
        points: np.ndarray,
        height: int,
        width: int,
        *,
        seq: int = 0,
        is_dense: bool = False,
    ) -> Any:
        """A PointCloud2 from a structured array (its dtype defines the fields).

        `is_dense` says that no point is invalid (unorganized clouds of returns only).
        """
        field_cls = self._t("sensor_msgs/msg/PointField")
        fields = [
            field_cls(name=name, offset=offset, datatype=DATATYPE_OF[np.dtype(fmt)], count=1)
            for name, (fmt, offset) in points.dtype.fields.items()
        ]
        step = points.dtype.itemsize
        return self._t(CLOUD_TYPE)(
            header=self.header(stamp_ns, frame_id, seq),
            height=height,
            width=width,
            fields=fields,
            is_bigendian=False,
            point_step=step,
            row_step=step * width,
            data=np.frombuffer(points.tobytes(), np.uint8),
            is_dense=is_dense,
        )

    def fix(
        self,
        stamp_ns: int,
        frame_id: str,
        lat: float,
        lon: float,
        alt: float,
        *,
        status: int,
        sigma_h: float | None,
        sigma_v: float | None,
        seq: int = 0,
        covariance_type: int | None = None,
    ) -> Any:
        """A NavSatFix with a diagonal ENU covariance (type unknown when the sigmas are None).

        `covariance_type` overrides the type (2, diagonal known, by default) as drivers set it.
        """
        cov = np.zeros(9)
        known = sigma_h is not None and sigma_v is not None
        if known:
            cov[0] = cov[4] = sigma_h**2
            cov[8] = sigma_v**2
        return self._t(FIX_TYPE)(
            header=self.header(stamp_ns, frame_id, seq),
            status=self._t("sensor_msgs/msg/NavSatStatus")(status=status, service=1),
            latitude=lat,
            longitude=lon,
            altitude=alt,
            position_covariance=cov,
            position_covariance_type=(
                (2 if covariance_type is None else covariance_type) if known else 0
            ),
        )

    def quaternion(self, yaw: float) -> Any:
        """A geometry_msgs/Quaternion of a rotation about z."""
        return self._t("geometry_msgs/msg/Quaternion")(
            x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))
        )

    def _rotation(self, turn: float | tuple[float, ...]) -> Any:
        if isinstance(turn, tuple):
            x, y, z, w = (float(q) for q in turn)
            return self._t("geometry_msgs/msg/Quaternion")(x=x, y=y, z=z, w=w)
        return self.quaternion(float(turn))

    def imu(self, stamp_ns: int, frame_id: str, yaw: float, yaw_sigma: float, seq: int = 0) -> Any:
        """An Imu carrying only an orientation (ENU yaw), as dual-antenna GNSS drivers publish."""
        vec = self._t("geometry_msgs/msg/Vector3")
        cov = np.zeros(9)
        cov[0] = cov[4] = (np.radians(0.5)) ** 2
        cov[8] = yaw_sigma**2
        unknown = np.zeros(9)
        unknown[0] = -1.0  # "not provided", per the message's documentation
        return self._t(IMU_TYPE)(
            header=self.header(stamp_ns, frame_id, seq),
            orientation=self.quaternion(yaw),
            orientation_covariance=cov,
            angular_velocity=vec(x=0.0, y=0.0, z=0.0),
            angular_velocity_covariance=unknown.copy(),
            linear_acceleration=vec(x=0.0, y=0.0, z=0.0),
            linear_acceleration_covariance=unknown.copy(),
        )

    def flag(self, value: bool) -> Any:
        """A std_msgs/Bool."""
        return self._t(BOOL_TYPE)(data=bool(value))

    def tf_static(
        self,
        stamp_ns: int,
        links: list[tuple[str, str, tuple[float, float, float], float | tuple[float, ...]]],
    ) -> Any:
        """A TFMessage of (parent, child, translation, rotation) transforms (static or not).

        The rotation is a yaw (radians) or a quaternion (x, y, z, w).
        """
        stamped = self._t("geometry_msgs/msg/TransformStamped")
        transform = self._t("geometry_msgs/msg/Transform")
        vec = self._t("geometry_msgs/msg/Vector3")
        return self._t(TF_TYPE)(
            transforms=[
                stamped(
                    header=self.header(stamp_ns, parent),
                    child_frame_id=child,
                    transform=transform(
                        translation=vec(x=t[0], y=t[1], z=t[2]), rotation=self._rotation(turn)
                    ),
                )
                for parent, child, t, turn in links
            ]
        )

    def float64(self, value: float) -> Any:
        """A std_msgs/Float64 (a plottable number)."""
        return self._t("std_msgs/msg/Float64")(data=float(value))

    def string(self, text: str) -> Any:
        """A std_msgs/String."""
        return self._t("std_msgs/msg/String")(data=str(text))

    def pose(
        self, stamp_ns: int, frame_id: str, xyz: tuple[float, float, float], yaw: float
    ) -> Any:
        """A geometry_msgs/PoseStamped with a rotation about z."""
        point = self._t("geometry_msgs/msg/Point")(x=xyz[0], y=xyz[1], z=xyz[2])
        return self._t("geometry_msgs/msg/PoseStamped")(
            header=self.header(stamp_ns, frame_id),
            pose=self._t("geometry_msgs/msg/Pose")(
                position=point, orientation=self.quaternion(yaw)
            ),
        )

    def line_strips(
        self,
        stamp_ns: int,
        frame_id: str,
        strips: list[tuple[str, np.ndarray]],
        *,
        width_m: float,
        rgba: tuple[float, float, float, float],
    ) -> Any:
        """A visualization_msgs/MarkerArray of named lines, as in RViz and Foxglove's 3D panel.

        One LINE_STRIP per (name, N x 3 points), and the name as a TEXT_VIEW_FACING label above
        the first point; lifetime 0 keeps them shown.
        """
        marker = self._t("visualization_msgs/msg/Marker")
        point = self._t("geometry_msgs/msg/Point")
        vec = self._t("geometry_msgs/msg/Vector3")
        color = self._t("std_msgs/msg/ColorRGBA")(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])
        pose = self._t("geometry_msgs/msg/Pose")(
            position=point(x=0.0, y=0.0, z=0.0), orientation=self.quaternion(0.0)
        )

        def make(ns: str, index: int, kind: int, *, points: list, text: str, at: Any) -> Any:
            placed = (
                pose
                if at is None
                else self._t("geometry_msgs/msg/Pose")(
                    position=at, orientation=self.quaternion(0.0)
                )
            )
            return marker(
                header=self.header(stamp_ns, frame_id),
                ns=ns,
                id=index,
                type=kind,
                action=marker.ADD,
                pose=placed,
                scale=vec(x=width_m, y=width_m, z=width_m if at is None else 0.6),
                color=color,
                lifetime=self._t("builtin_interfaces/msg/Duration")(sec=0, nanosec=0),
                frame_locked=False,
                points=points,
                colors=[],
                texture_resource="",
                texture=self._t("sensor_msgs/msg/CompressedImage")(
                    header=self.header(stamp_ns, frame_id), format="", data=np.zeros(0, np.uint8)
                ),
                uv_coordinates=[],
                text=text,
                mesh_resource="",
                mesh_file=self._t("visualization_msgs/msg/MeshFile")(
                    filename="", data=np.zeros(0, np.uint8)
                ),
                mesh_use_embedded_materials=False,
            )

        markers = []
        for index, (name, xyz) in enumerate(strips):
            line = [point(x=float(x), y=float(y), z=float(z)) for x, y, z in xyz]
            markers.append(make("lines", index, marker.LINE_STRIP, points=line, text=name, at=None))
            first = xyz[0]
            label = point(x=float(first[0]), y=float(first[1]), z=float(first[2]) + 1.0)
            markers.append(
                make("labels", index, marker.TEXT_VIEW_FACING, points=[], text=name, at=label)
            )
        return self._t("visualization_msgs/msg/MarkerArray")(markers=markers)

    def serialize(self, message: Any, msgtype: str) -> bytes | memoryview:
        """Serialize to CDR (ROS 2) or the ROS 1 wire format."""
        if self.ros_version == 1:
            return self.typestore.serialize_ros1(message, msgtype)
        return self.typestore.serialize_cdr(message, msgtype)

    def msgdef(self, msgtype: str) -> str:
        """The full message definition text, as embedded in MCAP schemas."""
        return self.typestore.generate_msgdef(msgtype, ros_version=self.ros_version)[0]


def header_stamp_ns(msg: Any) -> int:
    """A stamped message's header.stamp in integer nanoseconds."""
    stamp = msg.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def yaw_of_quaternion(x: float, y: float, z: float, w: float) -> float:
    """ENU yaw of an orientation quaternion (REP-103: 0 = east, counter-clockwise).

    NaN for a quaternion that is no rotation (all zeros, as drivers send before they have an
    orientation, or not finite): its formula would give a plausible but invented yaw. One that
    is not of unit length is the rotation of its normalised self, as tf2 reads it: the formula
    below does not depend on the length.
    """
    norm2 = x * x + y * y + z * z + w * w
    if not (np.isfinite(norm2) and norm2 > 1e-6):
        return float("nan")
    return float(np.arctan2(2.0 * (w * z + x * y), w * w + x * x - y * y - z * z))


NO_ORIENTATION = "zero or non-finite quaternions, or an Imu's orientation_covariance[0] of -1"


def heading_yaw(msg: Any) -> float:
    """ENU yaw of a heading message (Imu, QuaternionStamped, an Odometry's or a pose's), or NaN.

    NaN where the message holds no orientation (`NO_ORIENTATION`).
    """
    if getattr(msg, "orientation_covariance", (0.0,))[0] == -1.0:
        return float("nan")  # sensor_msgs/Imu's mark of "no orientation estimate"
    q = _orientation(msg)
    return yaw_of_quaternion(q.x, q.y, q.z, q.w)


def holds_no_heading(msg: Any) -> bool:
    """No orientation (`NO_ORIENTATION`), or the identity a driver leaves unset.

    A LiDAR's own IMU (ouster-ros, for one) publishes its Imu with the identity quaternion or
    without an orientation estimate, at a rate above any GNSS heading's. The identity alone is
    a possible heading, due east; the same identity message after message is none.
    """
    q = _orientation(msg)
    return bool(np.isnan(heading_yaw(msg))) or (q.x, q.y, q.z, q.w) == (0.0, 0.0, 0.0, 1.0)


def heading_body_frame(msg: Any) -> str:
    """The frame whose orientation a heading message gives ("" where it does not say).

    An Imu's or a QuaternionStamped's is its header's (REP-145: the sensor's own frame), an
    Odometry's its child_frame_id; a pose's header names its world frame, not its body's.
    """
    if hasattr(msg, "child_frame_id"):
        return str(msg.child_frame_id)
    return "" if hasattr(msg, "pose") else str(msg.header.frame_id)


def _orientation(msg: Any) -> Any:
    """The quaternion of an Imu, a QuaternionStamped, or the pose of an Odometry or a pose."""
    pose = getattr(msg, "pose", None)
    if pose is not None:  # a PoseStamped's Pose, or the Pose in a PoseWithCovariance
        return getattr(pose, "pose", pose).orientation
    return msg.orientation if hasattr(msg, "orientation") else msg.quaternion
