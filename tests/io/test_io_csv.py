"""CSV import: plain layout round trip, the flattened export layout, malformed files."""

from __future__ import annotations

import csv
import io

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from helpers.recordings import make_recording
from revertive.exceptions import ValidationError
from revertive.io import ImportPolicy, read_csv, write_csv
from revertive.robot import CHANNELS

FLAT_FIELDS = [
    ".endpoint_state.pose.position.x",
    ".endpoint_state.pose.position.y",
    ".endpoint_state.pose.position.z",
    ".endpoint_state.pose.orientation.x",
    ".endpoint_state.pose.orientation.y",
    ".endpoint_state.pose.orientation.z",
    ".endpoint_state.pose.orientation.w",
    ".wrench_stamped.wrench.force.x",
    ".wrench_stamped.wrench.force.y",
    ".wrench_stamped.wrench.force.z",
    ".wrench_stamped.wrench.torque.x",
    ".wrench_stamped.wrench.torque.y",
    ".wrench_stamped.wrench.torque.z",
]


def _num(v: float) -> str:
    return repr(float(v))


def test_plain_round_trip(tmp_path):
    rec = make_recording(n=80)
    rec.t = np.round(rec.t - rec.t[0], 9)  # ns resolution, starting at 0: exact through import
    write_csv(rec, tmp_path / "a.csv")
    back, report = read_csv(tmp_path / "a.csv")
    assert back.channels == CHANNELS
    np.testing.assert_array_equal(back.X, rec.X)
    np.testing.assert_allclose(back.t, rec.t, rtol=0, atol=1e-12)
    assert back.skill.tolist() == rec.skill.tolist()
    assert report.samples_written == 80 and report.accounted_for()


def _flat_file(path, n=30, tags=None, secs_col=True):
    rng = np.random.default_rng(0)
    X = rng.normal(size=(n, 13))
    tags = np.repeat([0, 1, 2, 5, 3, 4], -(-n // 6))[:n] if tags is None else tags
    stamps = 1504873614_000_000_000 + np.arange(n) * 10_000_000
    header = ["time", ".header.seq"]
    header += [".header.stamp.secs", ".header.stamp.nsecs"] if secs_col else []
    header += [
        ".endpoint_state.header.frame_id",
        *FLAT_FIELDS[:7],
        ".joint_state.name",
        *FLAT_FIELDS[7:],
        ".tag",
    ]
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for i in range(n):
            # receive time as the original exports write it, 777 ns after the header stamp
            sec, ns = divmod(int(stamps[i]) + 777, 10**9)
            clock = np.datetime64(sec, "s").astype(object).strftime("%Y/%m/%d/%H:%M:%S")
            row = [f"{clock}.{ns:09d}", str(i)]
            row += [str(stamps[i] // 10**9), str(stamps[i] % 10**9)] if secs_col else []
            row += [
                "base",
                *map(_num, X[i, :7]),
                "['head_nod', 'head_pan']",  # quoted cells with commas, as in the exports
                *map(_num, X[i, 7:]),
                str(tags[i]),
            ]
            w.writerow(row)
    return X, stamps, tags


def test_flattened_tag_multimodal_layout(tmp_path):
    path = tmp_path / "01-tag_multimodal.csv"
    X, stamps, tags = _flat_file(path)
    rec, report = read_csv(path)  # the shipped Baxter mapping is the default
    np.testing.assert_array_equal(rec.X, X)
    assert rec.metadata["t0_unix_ns"] == stamps[0]
    np.testing.assert_allclose(rec.t, (stamps - stamps[0]) * 1e-9)
    names = {0: "", 1: "pre_pick", 2: "pick", 5: "pre_pick_again", 3: "pre_place", 4: "place"}
    assert rec.skill.tolist() == [names[k] for k in tags]
    assert report.accounted_for() and "time from .header.stamp.secs" in report.notes[0]
    # without header stamp columns the receive-time column (ns) is used, and said so
    X2, stamps2, _ = _flat_file(tmp_path / "02-tag_multimodal.csv", secs_col=False)
    rec2, report2 = read_csv(tmp_path / "02-tag_multimodal.csv", "baxter_tag_multimodal")
    assert rec2.metadata["t0_unix_ns"] == stamps2[0] + 777
    assert "column 'time'" in report2.notes[0]


def test_flattened_missing_column_and_unknown_tag(tmp_path):
    path = tmp_path / "x-tag_multimodal.csv"
    _flat_file(path, n=12, tags=np.array([0, 1, 1, 2, 7, 2, 3, 3, 4, 4, 0, 0]))
    with pytest.raises(ValidationError, match=r"line 6: skill field tag has value '7'"):
        read_csv(path)
    rec, report = read_csv(path, policy=ImportPolicy(unknown_label="keep"))
    assert rec.skill[4] == "7" and report.n_repaired() == 1
    text = path.read_text().replace(".wrench_stamped.wrench.force.y", ".wrench.force.y")
    path.write_text(text)
    with pytest.raises(
        ValidationError, match=r"column '.wrench_stamped.wrench.force.y' \(channel fy"
    ):
        read_csv(path)


def _plain_text(n: int, seed: int) -> list[list[str]]:
    rng = np.random.default_rng(seed)
    rows = [["t", *CHANNELS, "skill"]]
    for i in range(n):
        rows.append([repr(0.01 * i), *map(_num, rng.normal(size=13)), "reach" if i > 2 else ""])
    return rows


def _dump(rows) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue()


@settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n=st.integers(3, 15),
    seed=st.integers(0, 1000),
    data=st.data(),
    kind=st.sampled_from(["text", "ragged", "nan", "backwards", "empty_time", "dup_stamp"]),
)
def test_malformed_plain_csv_is_reported_with_its_line(tmp_path_factory, n, seed, data, kind):
    rows = _plain_text(n, seed)
    i = data.draw(st.integers(2, n), label="data row (1-based, after the header)")
    j = data.draw(st.integers(1, 13), label="channel column")
    line = i + 1  # the header is line 1
    if kind == "text":
        rows[i][j] = data.draw(st.sampled_from(["abc", "1.2.3", "--1", "0x"]))
        expect = rf"line {line}, column '{CHANNELS[j - 1]}': .* is not a number"
    elif kind == "ragged":
        rows[i] = rows[i][:-2]
        expect = rf"line {line} has 13 cells, the header has 15"
    elif kind == "nan":
        rows[i][j] = data.draw(st.sampled_from(["nan", "", "inf", "-inf"]))
        expect = rf"line {line}: channel {CHANNELS[j - 1]} .* is (nan|inf|-inf)"
    elif kind == "backwards":
        rows[i][0] = repr(-1.0)
        expect = rf"line {line}: time goes backwards"
    elif kind == "empty_time":
        rows[i][0] = ""
        expect = rf"line {line}, column 't': time is missing"
    else:
        rows[i][0] = rows[i - 1][0]
        expect = rf"line {line}: same stamp .* as line {line - 1} with different values"
    path = tmp_path_factory.mktemp("csv") / "bad.csv"
    path.write_text(_dump(rows))
    policy = ImportPolicy(duplicate_stamps="error")
    with pytest.raises(ValidationError, match=expect) as err:
        read_csv(path, policy=policy)
    assert str(path) in str(err.value)


def test_csv_repairs_are_counted(tmp_path):
    rows = _plain_text(10, 0)
    rows[4][3] = "nan"
    rows[6][0], rows[7][0] = rows[7][0], rows[6][0]  # swap two times
    path = tmp_path / "r.csv"
    path.write_text(_dump(rows))
    rec, rep = read_csv(path, policy=ImportPolicy(nan="interpolate", non_monotonic="sort"))
    assert len(rec) == 10 and np.all(np.isfinite(rec.X)) and np.all(np.diff(rec.t) > 0)
    assert rep.repaired[path.name] == {
        "reordered: stamp earlier than the previous message's": 2,
        "non-finite value interpolated": 1,
    }
    # the interpolated value lies between its neighbours in time (linear interpolation)
    col = CHANNELS.index(CHANNELS[2])
    nb = [float(rows[3][3]), float(rows[5][3])]
    assert rec.X[3, col] == pytest.approx(np.mean(nb))
    rec, rep = read_csv(path, policy=ImportPolicy(nan="drop", non_monotonic="sort"))
    assert len(rec) == 9 and rep.n_dropped() == 1 and rep.accounted_for()


def test_empty_and_headerless(tmp_path):
    (tmp_path / "e.csv").write_text("")
    with pytest.raises(ValidationError, match="empty file"):
        read_csv(tmp_path / "e.csv")
    (tmp_path / "h.csv").write_text("t,x\n")
    with pytest.raises(ValidationError, match="no data rows"):
        read_csv(tmp_path / "h.csv")
    (tmp_path / "n.csv").write_text("a,b\n1,2\n")
    with pytest.raises(ValidationError, match="needs a 't' or 'time' column"):
        read_csv(tmp_path / "n.csv")
