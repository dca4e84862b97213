"""Recorded ROS bags as input: laser scans, odometry and RSSI (no ROS installation).

Bags are read and written with the pure-Python ``rosbags`` library: ROS 1
bags (a ``.bag`` file) and ROS 2 bags (a folder with ``metadata.yaml`` and a
``sqlite3`` or ``mcap`` storage file).

Messages read
-------------
``sensor_msgs/LaserScan``
    the laser scans z_{1:T} (Sec. III of the paper), as
    :class:`seethrough.laser.LaserScan`;
``nav_msgs/Odometry`` or ``tf2_msgs/TFMessage``
    the odometry poses (x, y, yaw) of the robot, from an Odometry topic or
    from the ``odom → base_link`` transforms of ``/tf``; interpolated at the
    scan times (yaw unwrapped first);
``seethrough_msgs/Rssi``
    one wireless measurement per message, a simple message defined here
    (:data:`RSSI_MSG`) and registered at read time from its ``.msg`` text::

        std_msgs/Header header          # stamp = time of the measurement
        string tx_id                    # transmitter (robot or position) id
        string rx_id                    # receiver id
        geometry_msgs/Point tx_position # metres, map frame (z unused)
        geometry_msgs/Point rx_position
        float64 rssi                    # dBm

    A robot publishing RSSI needs this file as ``msg/Rssi.msg`` of a
    ``seethrough_msgs`` package.  Instead of a topic, RSSI can come from a
    CSV side-car in the measurement format of :mod:`seethrough.measurements`
    with a ``time`` column (seconds, same clock as the bag), ``rssi_csv=``.

Times are message header stamps (the bag's receive time when a stamp is
zero), in seconds.  Topics are found by message type when not named; a
topic or type the reader cannot use raises ``ValueError`` listing what the
bag holds.

Typestores.  A ROS 1 bag, and a ROS 2 bag written by ``rosbags`` or by ROS 2
Iron or later, carries its message definitions; older ROS 2 bags do not, and
their messages are decoded with the typestore named by ``typestore=``
(:data:`TYPESTORES`, e.g. ``"ros2_humble"``; default ``"ros1_noetic"`` for a
``.bag`` file and ``"ros2_humble"`` for a folder).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from seethrough._validation import check_array, check_choice, fail

__all__ = [
    "LASER_SCAN",
    "ODOMETRY",
    "RSSI_MSG",
    "RSSI_MSGTYPE",
    "TF_MESSAGE",
    "TYPESTORES",
    "BagData",
    "read_bag",
    "write_bag",
]

LASER_SCAN = "sensor_msgs/msg/LaserScan"
"""Message type of laser scans."""
ODOMETRY = "nav_msgs/msg/Odometry"
"""Message type of odometry."""
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
"""Message type of ``/tf``."""
_TF_TYPES = (TF_MESSAGE, "tf/msg/tfMessage")
RSSI_MSGTYPE = "seethrough_msgs/msg/Rssi"
"""Message type of one RSSI measurement (definition :data:`RSSI_MSG`)."""
RSSI_MSG = """\
std_msgs/Header header
string tx_id
string rx_id
geometry_msgs/Point tx_position
geometry_msgs/Point rx_position
float64 rssi
"""
"""``.msg`` text of ``seethrough_msgs/msg/Rssi``."""
_TF_MSG = "geometry_msgs/TransformStamped[] transforms\n"


def _stores() -> Any:
    from rosbags.typesys import Stores

    return Stores


TYPESTORES = (
    "ros1_noetic",
    "ros2_foxy",
    "ros2_galactic",
    "ros2_humble",
    "ros2_iron",
    "ros2_jazzy",
    "ros2_kilted",
    "latest",
)
"""Typestore names accepted by ``typestore=`` (values of ``rosbags.typesys.Stores``)."""


@dataclass(frozen=True, kw_only=True)
class BagData:
    """What :func:`read_bag` found in a bag.

    Attributes
    ----------
    scans : list of seethrough.laser.LaserScan
        The laser scans, in time order (only those inside the odometry's time
        span when there is odometry).
    scan_times : ndarray, shape (T,)
        Time of each scan, seconds.
    odometry : ndarray, shape (T, 3) or None
        Odometry pose ``(x, y, θ)`` at each scan time (interpolated), in the
        odometry frame; ``None`` when the bag has no odometry.
    rssi : pandas.DataFrame or None
        Measurements in the format of :mod:`seethrough.measurements` with a
        ``time`` column (and ``tx_id``, ``rx_id`` when from a topic), time
        order; ``None`` when there is none.
    topics : dict
        Every topic of the bag and its message type.
    used : dict
        The topics read: keys ``"scan"``, ``"odom"``, ``"rssi"`` (``None``
        when absent).
    """

    scans: list[Any]
    scan_times: np.ndarray
    odometry: np.ndarray | None
    rssi: pd.DataFrame | None
    topics: dict[str, str] = field(default_factory=dict)
    used: dict[str, str | None] = field(default_factory=dict)


# --------------------------------------------------------------------------- typestores


def _is_ros1_path(path: Path) -> bool:
    return path.suffix == ".bag"


def _typestore(name: Any, ros1: bool) -> Any:
    """The rosbags typestore named ``name``, with the seethrough types registered."""
    from rosbags.typesys import get_types_from_msg, get_typestore

    stores = _stores()
    if name is None:
        name = "ros1_noetic" if ros1 else "ros2_humble"
    if isinstance(name, stores):
        store = name
    else:
        check_choice("typestore", name, TYPESTORES)
        store = stores(name)
    ts = get_typestore(store)
    types = dict(get_types_from_msg(RSSI_MSG, RSSI_MSGTYPE))
    if TF_MESSAGE not in ts.types:
        # ROS 1 Noetic's store lacks tf2_msgs; its definition is one line.
        types.update(get_types_from_msg(_TF_MSG, TF_MESSAGE))
    ts.register(types)
    return ts


# --------------------------------------------------------------------------- reading


def _describe_topics(topics: dict[str, str]) -> str:
    if not topics:
        return "no topics"
    return ", ".join(f"{t} ({m})" for t, m in sorted(topics.items()))


def _pick_topic(
    role: str,
    given: str | None,
    topics: dict[str, str],
    types: Sequence[str],
    *,
    required: bool,
    where: str,
) -> str | None:
    """The topic for ``role``: the one named, or the only one of a matching type."""
    arg = f"{role}_topic"
    if given is not None:
        if given not in topics:
            msg = f"{arg}: {where} has no topic {given!r}; it has {_describe_topics(topics)}"
            raise ValueError(msg)
        if topics[given] not in types:
            msg = (
                f"{arg}: expected a topic of type {' or '.join(types)}, got {given!r} of "
                f"type {topics[given]}; {where} has {_describe_topics(topics)}"
            )
            raise ValueError(msg)
        return given
    found = sorted(t for t, m in topics.items() if m in types)
    if len(found) > 1:
        msg = (
            f"{arg}: {where} has several topics of type {' or '.join(types)} "
            f"({', '.join(found)}); name one with {arg}="
        )
        raise ValueError(msg)
    if not found:
        if required:
            msg = (
                f"{where}: expected a topic of type {' or '.join(types)}, found none; "
                f"it has {_describe_topics(topics)}"
            )
            raise ValueError(msg)
        return None
    return found[0]


def _stamp(header: Any, bag_time: int) -> int:
    """Header stamp in nanoseconds (the bag's receive time when the stamp is zero)."""
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns != 0 else int(bag_time)


def _seconds(ns: np.ndarray) -> np.ndarray:
    # Whole seconds and the nanosecond remainder separately: converting epoch nanoseconds
    # (~1.7e18) to float64 first would round them to 256 ns.
    ns = np.asarray(ns, dtype=np.int64)
    return (ns // 1_000_000_000).astype(float) + (ns % 1_000_000_000) / 1e9


def _yaw(q: Any) -> float:
    # Rotation about z of a unit quaternion (the robot's heading).
    return float(np.arctan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y**2 + q.z**2)))


def _ids(values: list[str]) -> np.ndarray:
    # Same rule as the measurement CSV: integers when every id is a whole number.
    try:
        return np.array([int(v) for v in values], dtype=np.int64)
    except ValueError:
        return np.array(values, dtype=object)


def _interpolate_poses(t: np.ndarray, times: np.ndarray, poses: np.ndarray) -> np.ndarray:
    from seethrough.odometry import wrap_angle

    theta = np.unwrap(poses[:, 2])
    out = np.column_stack(
        [np.interp(t, times, poses[:, 0]), np.interp(t, times, poses[:, 1]),
         np.interp(t, times, theta)]
    )
    out[:, 2] = wrap_angle(out[:, 2])
    return out


def read_bag(
    path: str | os.PathLike[str],
    *,
    scan_topic: str | None = None,
    odom_topic: str | None = None,
    rssi_topic: str | None = None,
    typestore: str | None = None,
    rssi_csv: str | os.PathLike[str] | None = None,
    odom_frame: str = "odom",
    base_frame: str = "base_link",
) -> BagData:
    """Read laser scans, odometry and RSSI from a ROS 1 or ROS 2 bag.

    Parameters
    ----------
    path : str or path-like
        A ROS 1 ``.bag`` file or a ROS 2 bag folder (sqlite3 or mcap).
    scan_topic : str, optional
        Topic of ``sensor_msgs/LaserScan``; default: the bag's only one.
    odom_topic : str, optional
        Topic of ``nav_msgs/Odometry`` or ``tf2_msgs/TFMessage``; default:
        the bag's only Odometry topic, else ``/tf`` when it holds
        ``odom_frame → base_frame`` transforms, else no odometry.
    rssi_topic : str, optional
        Topic of ``seethrough_msgs/Rssi``; default: the bag's only one, if any.
    typestore : str, optional
        One of :data:`TYPESTORES`, for bags that carry no message definitions
        (see the module docstring).
    rssi_csv : str or path-like, optional
        A measurement CSV with a ``time`` column, read instead of an RSSI
        topic.
    odom_frame, base_frame : str
        Frames of the odometry transform looked for in ``/tf``.

    Returns
    -------
    BagData
        Scans, their times, odometry at the scan times and RSSI.  Scans
        outside the odometry's time span are dropped (with a warning),
        because their poses would have to be extrapolated.

    Raises
    ------
    FileNotFoundError
        If ``path`` does not exist.
    ValueError
        If the bag cannot be read, a named topic is missing or of the wrong
        type, no scan topic exists, a topic choice is ambiguous, or a message
        cannot be decoded (the message lists the bag's topics and types).

    Examples
    --------
    >>> data = read_bag("run.bag")                               # doctest: +SKIP
    >>> result = run_slam(data.scans, data.odometry, grid)       # doctest: +SKIP
    """
    from rosbags.highlevel import AnyReader, AnyReaderError

    from seethrough.laser import LaserScan

    path = Path(path)
    if not path.exists():
        msg = f"{path}: bag not found"
        raise FileNotFoundError(msg)
    where = f"bag {path}"
    ros1 = path.is_file()
    default = _typestore(typestore, ros1)
    try:
        reader = AnyReader([path], default_typestore=default)
        reader.open()
    except AnyReaderError as exc:
        msg = f"{where}: cannot read it as a ROS {'1' if ros1 else '2'} bag ({exc})"
        raise ValueError(msg) from None
    try:
        topics = {name: info.msgtype or "(mixed types)" for name, info in reader.topics.items()}
        s_topic = _pick_topic("scan", scan_topic, topics, (LASER_SCAN,), required=True,
                              where=where)
        o_topic = _pick_topic("odom", odom_topic, topics, (ODOMETRY, *_TF_TYPES),
                              required=False, where=where) if odom_topic is not None else None
        if odom_topic is None:
            o_topic = _pick_topic("odom", None, topics, (ODOMETRY,), required=False, where=where)
            if o_topic is None and "/tf" in topics and topics["/tf"] in _TF_TYPES:
                o_topic = "/tf"
        r_topic = None
        if rssi_csv is not None:
            if rssi_topic is not None:
                msg = "rssi_csv: expected either rssi_topic or rssi_csv, got both"
                raise ValueError(msg)
        else:
            r_topic = _pick_topic("rssi", rssi_topic, topics, (RSSI_MSGTYPE,), required=False,
                                  where=where)
        wanted = {t for t in (s_topic, o_topic, r_topic) if t is not None}
        conns = [c for c in reader.connections if c.topic in wanted]

        scan_rows: list[tuple[int, Any]] = []
        odom_rows: list[tuple[int, float, float, float]] = []
        rssi_rows: list[tuple[Any, ...]] = []
        for conn, bag_time, raw in reader.messages(connections=conns):
            try:
                m = reader.deserialize(raw, conn.msgtype)
            except (AnyReaderError, KeyError) as exc:
                msg = (
                    f"{where}: cannot decode topic {conn.topic!r} of type {conn.msgtype} "
                    f"({exc}); the bag carries no definition for it: pass typestore= one of "
                    f"{', '.join(TYPESTORES)}"
                )
                raise ValueError(msg) from None
            if conn.topic == s_topic:
                scan_rows.append((_stamp(m.header, bag_time), LaserScan.from_msg(m)))
            elif conn.topic == o_topic and conn.msgtype == ODOMETRY:
                p = m.pose.pose
                odom_rows.append((_stamp(m.header, bag_time), float(p.position.x),
                                  float(p.position.y), _yaw(p.orientation)))
            elif conn.topic == o_topic:
                for tr in m.transforms:
                    if (tr.header.frame_id.lstrip("/") == odom_frame
                            and tr.child_frame_id.lstrip("/") == base_frame):
                        t = tr.transform.translation
                        odom_rows.append((_stamp(tr.header, bag_time), float(t.x),
                                          float(t.y), _yaw(tr.transform.rotation)))
            else:
                rssi_rows.append((
                    _stamp(m.header, bag_time), str(m.tx_id), str(m.rx_id),
                    float(m.tx_position.x), float(m.tx_position.y),
                    float(m.rx_position.x), float(m.rx_position.y), float(m.rssi),
                ))
    finally:
        reader.close()

    if o_topic is not None and not odom_rows:
        if odom_topic is not None:
            msg = (
                f"odom_topic: {where}, topic {o_topic!r} holds no {odom_frame} -> {base_frame} "
                "transform; set odom_frame= and base_frame="
            )
            raise ValueError(msg)
        o_topic = None
    if not scan_rows:
        msg = f"{where}: topic {s_topic!r} has no messages"
        raise ValueError(msg)

    scan_rows.sort(key=lambda r: r[0])
    scan_ns = np.array([r[0] for r in scan_rows], dtype=np.int64)
    scans = [r[1] for r in scan_rows]
    odometry = None
    if odom_rows:
        odom_rows.sort(key=lambda r: r[0])
        o_ns = np.array([r[0] for r in odom_rows], dtype=np.int64)
        o_pose = np.array([r[1:] for r in odom_rows], dtype=float)
        inside = (scan_ns >= o_ns[0]) & (scan_ns <= o_ns[-1])
        if not inside.all():
            warnings.warn(
                f"{where}: {int((~inside).sum())} of {inside.size} scans lie outside the "
                f"odometry's time span and were dropped",
                stacklevel=2,
            )
        if not inside.any():
            msg = f"{where}: no scan lies inside the time span of odometry topic {o_topic!r}"
            raise ValueError(msg)
        scans = [s for s, keep in zip(scans, inside, strict=True) if keep]
        scan_ns = scan_ns[inside]
        # Interpolate on nanoseconds relative to the first odometry stamp, so that
        # float64 keeps nanosecond resolution for runs of any length.
        odometry = _interpolate_poses(
            (scan_ns - o_ns[0]).astype(float), (o_ns - o_ns[0]).astype(float), o_pose
        )

    rssi = None
    if rssi_csv is not None:
        from seethrough.measurements import read_measurements

        rssi = read_measurements(rssi_csv)
        if "time" not in rssi.columns:
            msg = f"{rssi_csv}, line 1: expected a 'time' column to key RSSI to the bag"
            raise ValueError(msg)
        rssi = rssi.sort_values("time", kind="stable").reset_index(drop=True)
    elif rssi_rows:
        from seethrough.measurements import measurement_frame

        rssi_rows.sort(key=lambda r: r[0])
        cols = list(zip(*rssi_rows, strict=True))
        rssi = measurement_frame(
            np.column_stack([cols[3], cols[4]]),
            np.column_stack([cols[5], cols[6]]),
            np.array(cols[7], dtype=float),
            time=_seconds(np.array(cols[0], dtype=np.int64)),
            tx_id=_ids(list(cols[1])),
            rx_id=_ids(list(cols[2])),
        )
    return BagData(
        scans=scans,
        scan_times=_seconds(scan_ns),
        odometry=odometry,
        rssi=rssi,
        topics=topics,
        used={"scan": s_topic, "odom": o_topic, "rssi": r_topic},
    )


# --------------------------------------------------------------------------- writing


def _ns(t: float) -> int:
    # Whole seconds and the fraction separately (t − floor(t) is exact in float64), so
    # that epoch times keep every representable nanosecond.
    t = float(t)
    sec = np.floor(t)
    return int(sec) * 1_000_000_000 + int(round((t - sec) * 1e9))


class _MessageFactory:
    """Builds messages of one typestore (ROS 1 headers have ``seq``, ROS 2 ones do not)."""

    def __init__(self, ts: Any) -> None:
        self.ts = ts
        self.t = ts.types
        self.ros1_header = "seq" in self.t["std_msgs/msg/Header"].__dataclass_fields__
        self.seq = 0

    def header(self, ns: int, frame_id: str) -> Any:
        sec, nanosec = divmod(int(ns), 1_000_000_000)
        stamp = self.t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)
        if self.ros1_header:
            self.seq += 1
            return self.t["std_msgs/msg/Header"](seq=self.seq, stamp=stamp, frame_id=frame_id)
        return self.t["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)

    def point(self, x: float, y: float) -> Any:
        return self.t["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0)

    def quaternion(self, yaw: float) -> Any:
        return self.t["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=float(np.sin(yaw / 2)), w=float(np.cos(yaw / 2))
        )

    def scan(self, ns: int, scan: Any, frame_id: str) -> Any:
        return self.t[LASER_SCAN](
            header=self.header(ns, frame_id),
            angle_min=float(scan.angle_min),
            angle_max=float(scan.angle_max),
            angle_increment=float(scan.angle_increment),
            time_increment=float(getattr(scan, "time_increment", 0.0)),
            scan_time=float(getattr(scan, "scan_time", 0.0)),
            range_min=float(scan.range_min),
            range_max=float(scan.range_max),
            ranges=np.asarray(scan.ranges, dtype=np.float32),
            intensities=np.zeros(0, dtype=np.float32),
        )

    def odometry(self, ns: int, pose: np.ndarray, odom_frame: str, base_frame: str) -> Any:
        t = self.t
        zero3 = t["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        return t[ODOMETRY](
            header=self.header(ns, odom_frame),
            child_frame_id=base_frame,
            pose=t["geometry_msgs/msg/PoseWithCovariance"](
                pose=t["geometry_msgs/msg/Pose"](
                    position=self.point(pose[0], pose[1]), orientation=self.quaternion(pose[2])
                ),
                covariance=np.zeros(36),
            ),
            twist=t["geometry_msgs/msg/TwistWithCovariance"](
                twist=t["geometry_msgs/msg/Twist"](linear=zero3, angular=zero3),
                covariance=np.zeros(36),
            ),
        )

    def tf(self, ns: int, pose: np.ndarray, odom_frame: str, base_frame: str) -> Any:
        t = self.t
        tr = t["geometry_msgs/msg/TransformStamped"](
            header=self.header(ns, odom_frame),
            child_frame_id=base_frame,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=float(pose[0]), y=float(pose[1]),
                                                           z=0.0),
                rotation=self.quaternion(pose[2]),
            ),
        )
        return t[TF_MESSAGE](transforms=[tr])

    def rssi(self, ns: int, row: dict[str, Any]) -> Any:
        return self.t[RSSI_MSGTYPE](
            header=self.header(ns, "map"),
            tx_id=str(row.get("tx_id", "")),
            rx_id=str(row.get("rx_id", "")),
            tx_position=self.point(row["tx_x"], row["tx_y"]),
            rx_position=self.point(row["rx_x"], row["rx_y"]),
            rssi=float(row["rssi"]),
        )


def write_bag(
    path: str | os.PathLike[str],
    *,
    scans: Sequence[Any],
    scan_times: Any,
    odometry: Any = None,
    odom_times: Any = None,
    rssi: pd.DataFrame | None = None,
    typestore: str | None = None,
    storage: str = "sqlite3",
    odom_as: str = "odometry",
    scan_topic: str = "/scan",
    odom_topic: str | None = None,
    rssi_topic: str = "/rssi",
    frame_id: str = "laser",
    odom_frame: str = "odom",
    base_frame: str = "base_link",
    force: bool = False,
) -> Path:
    """Write scans, odometry and RSSI to a ROS 1 or ROS 2 bag (e.g. a simulated run).

    Parameters
    ----------
    path : str or path-like
        Ending in ``.bag``: a ROS 1 bag file; otherwise a ROS 2 bag folder.
    scans : sequence of seethrough.laser.LaserScan
        The scans.
    scan_times : array_like, shape (T,)
        Their times, seconds (written at nanosecond resolution).
    odometry : array_like, shape (N, 3), optional
        Odometry poses ``(x, y, θ)``.
    odom_times : array_like, shape (N,), optional
        Their times; default ``scan_times`` (then N must equal T).
    rssi : pandas.DataFrame, optional
        Measurements (measurement format) with a ``time`` column; written as
        ``seethrough_msgs/Rssi`` messages.
    typestore : str, optional
        One of :data:`TYPESTORES`; default ``"ros1_noetic"`` for a ``.bag``
        path, ``"ros2_humble"`` otherwise.
    storage : {"sqlite3", "mcap"}
        ROS 2 storage plugin.
    odom_as : {"odometry", "tf"}
        Write odometry as ``nav_msgs/Odometry`` on ``odom_topic`` (default
        ``/odom``) or as ``odom_frame → base_frame`` transforms on
        ``odom_topic`` (default ``/tf``).
    scan_topic, rssi_topic : str
        Topic names.
    frame_id, odom_frame, base_frame : str
        Frame of the scans, and of the odometry transform.
    force : bool, default False
        Replace an existing bag.

    Returns
    -------
    pathlib.Path
        The bag written.  It appears only when complete.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Writer2

    path = Path(path)
    ros1 = _is_ros1_path(path)
    check_choice("storage", storage, ("sqlite3", "mcap"))
    check_choice("odom_as", odom_as, ("odometry", "tf"))
    ts = _typestore(typestore, ros1)
    if ros1 != ("seq" in ts.types["std_msgs/msg/Header"].__dataclass_fields__):
        fail("typestore", f"a ROS {'1' if ros1 else '2'} typestore for {path.name!r}",
             typestore)
    t_scan = check_array("scan_times", scan_times, ndim=1)
    if t_scan.shape[0] != len(scans):
        fail("scan_times", f"one time per scan ({len(scans)})", t_scan)
    odo = None
    if odometry is not None:
        odo = check_array("odometry", odometry, shape=(None, 3))
        t_odo = t_scan if odom_times is None else check_array("odom_times", odom_times, ndim=1)
        if t_odo.shape[0] != odo.shape[0]:
            fail("odom_times", f"one time per odometry pose ({odo.shape[0]})", t_odo)
    if rssi is not None:
        from seethrough.measurements import check_measurements

        check_measurements("rssi", rssi)
        if "time" not in rssi.columns:
            fail("rssi", "a measurement frame with a 'time' column", list(rssi.columns))
    if odom_topic is None:
        odom_topic = "/odom" if odom_as == "odometry" else "/tf"
    if path.exists() and not force:
        msg = f"{path} already exists; pass force=True to replace it"
        raise FileExistsError(msg)

    make = _MessageFactory(ts)
    events: list[tuple[int, int, Any]] = []  # (ns, order, (topic, msgtype, message))
    for t, scan in zip(t_scan, scans, strict=True):
        events.append((_ns(t), 0, (scan_topic, LASER_SCAN, make.scan(_ns(t), scan, frame_id))))
    if odo is not None:
        for t, pose in zip(t_odo, odo, strict=True):
            if odom_as == "odometry":
                m = (odom_topic, ODOMETRY, make.odometry(_ns(t), pose, odom_frame, base_frame))
            else:
                m = (odom_topic, TF_MESSAGE, make.tf(_ns(t), pose, odom_frame, base_frame))
            events.append((_ns(t), 1, m))
    if rssi is not None:
        # Column by column: a row of a frame with numeric ids would turn them into floats.
        cols = {c: rssi[c].tolist() for c in rssi.columns}
        for i in range(len(rssi)):
            row = {c: v[i] for c, v in cols.items()}
            ns = _ns(row["time"])
            events.append((ns, 2, (rssi_topic, RSSI_MSGTYPE, make.rssi(ns, row))))
    events.sort(key=lambda e: (e[0], e[1]))
    serialize = ts.serialize_ros1 if ros1 else ts.serialize_cdr

    path.parent.mkdir(parents=True, exist_ok=True)
    # rosbags refuses an existing target and names a ROS 2 bag's files after
    # its folder: stage the bag under its final name in a private folder
    # beside the target, then rename it into place.
    with tempfile.TemporaryDirectory(prefix=f".{path.name}.", dir=path.parent) as staging:
        staged = Path(staging) / path.name
        if ros1:
            writer: Any = Writer1(staged)
        else:
            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            writer = Writer2(staged, version=Writer2.VERSION_LATEST, storage_plugin=plugin)
        with writer:
            conns: dict[str, Any] = {}
            for ns, _, (topic, msgtype, message) in events:
                if topic not in conns:
                    conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
                writer.write(conns[topic], ns, serialize(message, msgtype))
        if path.exists():
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
        staged.rename(path)
    return path
