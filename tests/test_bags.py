"""ROS bag input and output (seethrough.bags) through rosbags, ROS 1 and ROS 2.

Every bag is written in ``tmp_path`` and read back; the expected values are
the ones written (exact where the formats store them exactly).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from seethrough.bags import read_bag, write_bag
from seethrough.laser import LaserScan
from seethrough.measurements import measurement_frame, write_measurements

T0 = 1_700_000_000.0  # an epoch time; + k/4 s is exact in float64 and in nanoseconds


def _scans(rng: np.random.Generator, n: int) -> list[LaserScan]:
    out = []
    for _ in range(n):
        # Ranges on a 1/1024 m lattice are exact in float32 (the message's type).
        r = rng.integers(100, 5000, size=9) / 1024.0
        r[2] = np.inf  # no return
        out.append(LaserScan(angle_min=-1.0, angle_max=1.0, angle_increment=0.25,
                             range_min=0.0625, range_max=5.5, ranges=r))
    return out


def _rssi(rng: np.random.Generator, times: np.ndarray) -> pd.DataFrame:
    m = times.size
    return measurement_frame(
        rng.normal(size=(m, 2)), rng.normal(size=(m, 2)), rng.normal(-60.0, 5.0, size=m),
        time=times, tx_id=np.arange(m) % 3, rx_id=np.arange(m) % 5 + 10,
    )


def _assert_same_scans(got: list[LaserScan], want: list[LaserScan]) -> None:
    assert len(got) == len(want)
    for a, b in zip(got, want, strict=True):
        for name in ("angle_min", "angle_max", "angle_increment", "range_min", "range_max"):
            # The message stores these as float32; the values written are float32-exact.
            assert getattr(a, name) == getattr(b, name), name
        np.testing.assert_array_equal(a.ranges, b.ranges)


@pytest.mark.parametrize(
    ("name", "storage"),
    [("run.bag", "sqlite3"), ("run_sqlite", "sqlite3"), ("run_mcap", "mcap")],
)
def test_round_trip_scans_odometry_rssi(tmp_path, name, storage) -> None:
    rng = np.random.default_rng(0)
    n = 6
    scans = _scans(rng, n)
    times = T0 + np.arange(n) / 4.0
    odom = np.column_stack([rng.normal(size=n), rng.normal(size=n),
                            rng.uniform(-3.0, 3.0, size=n)])
    rssi = _rssi(rng, T0 + np.array([0.1, 0.6, 1.1]))
    path = write_bag(tmp_path / name, scans=scans, scan_times=times, odometry=odom,
                     rssi=rssi, storage=storage)
    data = read_bag(path)
    assert data.used == {"scan": "/scan", "odom": "/odom", "rssi": "/rssi"}
    _assert_same_scans(data.scans, scans)
    np.testing.assert_array_equal(data.scan_times, times)
    # x, y are float64 in the message (exact); θ goes through a quaternion and atan2.
    np.testing.assert_array_equal(data.odometry[:, :2], odom[:, :2])
    np.testing.assert_allclose(data.odometry[:, 2], odom[:, 2], rtol=0, atol=1e-12)
    for col in ("tx_x", "tx_y", "rx_x", "rx_y", "rssi"):
        np.testing.assert_array_equal(data.rssi[col].to_numpy(), rssi[col].to_numpy())
    # Stamps are nanoseconds; T0 + 0.1 is not a whole number of them in float64.
    np.testing.assert_allclose(data.rssi["time"], rssi["time"], rtol=0, atol=1e-6)
    np.testing.assert_array_equal(data.rssi["tx_id"], rssi["tx_id"])
    np.testing.assert_array_equal(data.rssi["rx_id"], rssi["rx_id"])


def test_odometry_from_tf_and_interpolated_at_scan_times(tmp_path) -> None:
    # Odometry at 10 Hz on a constant-velocity arc; scans in between.  Linear
    # interpolation of a linear function of time is exact, and the heading crosses ±π.
    t_odo = T0 + np.arange(11) / 10.0
    s = t_odo - T0
    odom = np.column_stack([0.5 * s, -0.2 * s, np.angle(np.exp(1j * (3.0 + 0.5 * s)))])
    t_scan = T0 + np.array([0.025, 0.35, 0.675, 0.95])
    scans = _scans(np.random.default_rng(1), t_scan.size)
    path = write_bag(tmp_path / "tf.bag", scans=scans, scan_times=t_scan, odometry=odom,
                     odom_times=t_odo, odom_as="tf")
    data = read_bag(path)
    assert data.used["odom"] == "/tf"
    u = data.scan_times - T0
    want = np.column_stack([0.5 * u, -0.2 * u, np.angle(np.exp(1j * (3.0 + 0.5 * u)))])
    # Times are float64 epoch seconds (2.4e-7 s resolution) and the arc is ~1 m/s.
    np.testing.assert_allclose(data.odometry, want, rtol=0, atol=1e-6)
    np.testing.assert_allclose(data.scan_times, t_scan, rtol=0, atol=1e-6)


def test_scans_outside_odometry_span_are_dropped(tmp_path) -> None:
    scans = _scans(np.random.default_rng(2), 4)
    t_scan = T0 + np.arange(4) / 4.0
    odom = np.zeros((2, 3))
    path = write_bag(tmp_path / "short.bag", scans=scans, scan_times=t_scan, odometry=odom,
                     odom_times=t_scan[1:3])
    with pytest.warns(UserWarning, match="2 of 4 scans"):
        data = read_bag(path)
    np.testing.assert_array_equal(data.scan_times, t_scan[1:3])
    _assert_same_scans(data.scans, scans[1:3])


def test_rssi_from_csv_side_car(tmp_path) -> None:
    rng = np.random.default_rng(3)
    scans = _scans(rng, 2)
    path = write_bag(tmp_path / "scans.bag", scans=scans, scan_times=T0 + np.arange(2) / 4.0)
    rssi = _rssi(rng, T0 + np.array([0.5, 0.25]))
    csv = write_measurements(tmp_path / "rssi.csv", rssi)
    data = read_bag(path, rssi_csv=csv)
    assert data.odometry is None
    np.testing.assert_array_equal(data.rssi["time"], np.sort(rssi["time"]))
    np.testing.assert_array_equal(data.rssi["rssi"], rssi["rssi"].to_numpy()[::-1])
    no_time = write_measurements(tmp_path / "no_time.csv", rssi.drop(columns="time"))
    with pytest.raises(ValueError, match="'time' column"):
        read_bag(path, rssi_csv=no_time)


def test_unknown_topics_and_types_are_named(tmp_path) -> None:
    rng = np.random.default_rng(4)
    scans = _scans(rng, 2)
    times = T0 + np.arange(2) / 4.0
    path = write_bag(tmp_path / "a.bag", scans=scans, scan_times=times, odometry=np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"no topic '/laser'.*/odom \(nav_msgs/msg/Odometry\)"):
        read_bag(path, scan_topic="/laser")
    with pytest.raises(ValueError, match=r"scan_topic: expected .*LaserScan.*'/odom'.*Odometry"):
        read_bag(path, scan_topic="/odom")
    with pytest.raises(ValueError, match=r"odom_topic: expected .*Odometry.*'/scan'.*LaserScan"):
        read_bag(path, odom_topic="/scan")
    with pytest.raises(ValueError, match="typestore: expected one of"):
        read_bag(path, typestore="ros3_future")
    with pytest.raises(FileNotFoundError, match="missing.bag"):
        read_bag(tmp_path / "missing.bag")
    # A bag without scans.
    odo_only = tmp_path / "odo_only"
    write_bag(odo_only, scans=[], scan_times=np.zeros(0), odometry=np.zeros((2, 3)),
              odom_times=times, typestore="ros2_humble")
    with pytest.raises(ValueError, match=r"LaserScan, found none; it has /odom"):
        read_bag(odo_only)


def test_write_refuses_to_overwrite_and_checks_typestore(tmp_path) -> None:
    scans = _scans(np.random.default_rng(5), 1)
    path = write_bag(tmp_path / "x.bag", scans=scans, scan_times=[T0])
    with pytest.raises(FileExistsError, match="x.bag"):
        write_bag(path, scans=scans, scan_times=[T0])
    write_bag(path, scans=scans, scan_times=[T0 + 1.0], force=True)
    assert read_bag(path).scan_times.tolist() == [T0 + 1.0]
    with pytest.raises(ValueError, match="typestore: expected a ROS 1 typestore"):
        write_bag(tmp_path / "y.bag", scans=scans, scan_times=[T0], typestore="ros2_humble")
