"""The scan CLI, sequence optimisation and view files."""

import json
import os

import numpy as np
import pytest

from warp_etaik._src.ik.sequence import best_chain, chain_cost
from warp_etaik.apps.cli import main
from warp_etaik.apps.viewpoints import load_views, sphere_views


@pytest.fixture(scope="module")
def scan_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("scan")
    rc = main(["scan", "--views", "3", "--method", "closed-form", "--compare", "distance", "--num-seeds", "32",
               "--top-k", "3", "--out", str(out), "--quiet"])
    return rc, out


def test_cli_scan_writes_complete_report(scan_run, ur5_iiwa):
    rc, out = scan_run
    assert rc == 0
    def strict(name):
        raise AssertionError(f"report.json holds {name}, which strict JSON parsers reject")

    report = json.loads((out / "report.json").read_text(), parse_constant=strict)
    assert report["complete"] is True
    assert set(report["methods"]) == {"closed-form", "distance"}
    for name, m in report["methods"].items():
        assert len(m["views"]) == 3
        assert m["sequence_total"] <= m["greedy_total"] + 1e-9
        assert m["simulation"]["max_tracking_error"] < 0.05
        for rec in m["simulation"]["recording"]:
            assert (out / rec).stat().st_size > 1000
        # the reported per-move TOPPRA times are recomputable from the stored configurations
        from warp_etaik._src.time.timing import execution_time

        qs = [np.array(report["q_start"])] + [np.array(v["q"]) for v in m["views"]]
        t = execution_time(ur5_iiwa, np.array(qs[:-1]), np.array(qs[1:]), method="toppra")
        np.testing.assert_allclose(t, [v["time"] for v in m["views"]], rtol=1e-6)
        assert abs(sum(v["time"] for v in m["views"]) - m["toppra_total"]) < 1e-6
        assert name in {r["method"] for r in report["summary"]}
    for png in report["plots"]:
        assert (out / png).stat().st_size > 5000


def test_sequence_dp_never_worse_than_greedy(rng):
    for _ in range(50):
        sizes = rng.integers(1, 6, size=5)
        start = rng.uniform(0, 3, size=sizes[0])
        costs = [rng.uniform(0, 3, size=(sizes[i], sizes[i + 1])) for i in range(len(sizes) - 1)]
        choice, total = best_chain(start, costs)
        assert abs(chain_cost(start, costs, choice) - total) < 1e-12
        greedy = [int(np.argmin(start))]
        for c in costs:
            greedy.append(int(np.argmin(c[greedy[-1]])))
        assert total <= chain_cost(start, costs, greedy) + 1e-12
        # brute force on small layers
        import itertools

        best = min(chain_cost(start, costs, list(ch)) for ch in itertools.product(*[range(s) for s in sizes]))
        assert abs(best - total) < 1e-12


def test_sphere_views_look_at_the_object():
    from warp_etaik._src.model.transforms import quat_to_matrix

    v = sphere_views(10, standoff=0.5)
    assert v.shape == (10, 7)
    np.testing.assert_allclose(np.linalg.norm(v[:, :3], axis=1), 0.5, atol=1e-9)
    z = quat_to_matrix(v[:, 3:])[:, :, 2]
    np.testing.assert_allclose(np.einsum("ij,ij->i", z, -v[:, :3] / 0.5), 1.0, atol=1e-9)


def test_views_file_round_trip_and_errors(tmp_path):
    v = sphere_views(4)
    (tmp_path / "v.json").write_text(json.dumps({"views": v.tolist()}))
    np.testing.assert_allclose(load_views(str(tmp_path / "v.json")), v, atol=1e-12)
    (tmp_path / "v.csv").write_text("x,y,z,qx,qy,qz,qw\n" + "\n".join(",".join(map(str, r)) for r in v))
    np.testing.assert_allclose(load_views(str(tmp_path / "v.csv")), v, atol=1e-12)
    (tmp_path / "bad.json").write_text(json.dumps({"views": [[0, 0, 0.4, 0, 0, 0, 1], [0, 0, 0.4, 0, 0, 1]]}))
    with pytest.raises(ValueError, match="view 1 must be 7 numbers"):
        load_views(str(tmp_path / "bad.json"))
    (tmp_path / "nonunit.csv").write_text("0,0,0.4,0,0,0,3\n")
    with pytest.raises(ValueError, match="norm"):
        load_views(str(tmp_path / "nonunit.csv"))


def test_cli_bad_input(tmp_path, capsys):
    (tmp_path / "bad.json").write_text("{not json")
    assert main(["scan", "--views-file", str(tmp_path / "bad.json"), "--out", str(tmp_path / "o1")]) == 2
    assert "cannot read views" in capsys.readouterr().err
    assert main(["scan", "--system", "tri_franka", "--out", str(tmp_path / "o2")]) == 2
    assert "unknown system" in capsys.readouterr().err
    assert main(["scan", "--device", "cpuu", "--out", str(tmp_path / "o2")]) == 2
    assert "--device 'cpuu' is not available" in capsys.readouterr().err
    ro = tmp_path / "ro"
    ro.mkdir()
    os.chmod(ro, 0o500)
    try:
        if os.access(ro, os.W_OK):  # root ignores permissions: use a path under a file instead
            target = str(tmp_path / "bad.json" / "out")
        else:
            target = str(ro / "out")
        assert main(["scan", "--views", "2", "--out", target]) == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        os.chmod(ro, 0o700)
    for d in ("o1", "o2"):
        assert not (tmp_path / d / "report.json").exists()
    # --model is a path or a bundled model's name: a missing one is named as such, not as "no bundled model"
    assert main(["scan", "--model", str(tmp_path / "nope.pt"), "--out", str(tmp_path / "o3")]) == 2
    assert "no time-model checkpoint at" in capsys.readouterr().err
    for flag, value, match in (("--cap-angle", "500", "--cap-angle"), ("--cap-angle", "nan", "--cap-angle"),
                               ("--standoff", "nan", "standoff")):
        assert main(["scan", flag, value, "--out", str(tmp_path / "o4")]) == 2
        assert match in capsys.readouterr().err


def test_scan_reports_an_unreachable_view_and_takes_the_systems_own_options(tmp_path):
    """A view no seed reaches is kept as a failed view (its best attempt), not a crash; without --enable the scan
    switches on the viewpoint sphere only where the system has one (dual_franka has none)."""
    from warp_etaik._src.model.system_files import system_options

    assert system_options("ur5_iiwa") == ("viewpoint_sphere",) and system_options("dual_franka") == ()
    views = tmp_path / "views.json"
    views.write_text(json.dumps({"views": [[0, 0, 0.45, 1, 0, 0, 0], [5, 0, 0, 0, 0, 0, 1]]}))  # 5 m: out of reach
    out = tmp_path / "out"
    assert main(["scan", "--system", "dual_franka", "--views-file", str(views), "--num-seeds", "8", "--no-simulate",
                 "--no-reorder", "--method", "distance", "--compare", "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["config"]["enable"] == []
    assert report["config"]["views"] == 2  # the views of the file, not the --views default
    m = report["methods"]["distance"]
    assert m["success"] is False and [v["success"] for v in m["views"]] == [True, False]
    assert m["views"][1]["position_error"] > 1.0


def test_reports_are_strict_json_written_atomically(tmp_path):
    """NaN (e.g. no tracking error without the simulation) is written as null; a write that fails half-way
    leaves the previous file as it was and no temporary file behind."""
    from warp_etaik._src.core.files import atomic_write, write_json

    path = str(tmp_path / "report.json")
    write_json(path, {"nan": np.nan, "inf": -np.inf, "f32": np.float32(1.5), "arr": np.arange(2), "ok": np.bool_(1)})
    assert json.loads(open(path).read(), parse_constant=pytest.fail) == {"nan": None, "inf": None, "f32": 1.5,
                                                                       "arr": [0, 1], "ok": True}
    before = open(path).read()

    def half(f):
        f.write("{\"partial\": ")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, half, mode="w")
    assert open(path).read() == before and os.listdir(tmp_path) == ["report.json"]


def test_a_complete_report_is_kept_unless_forced(scan_run, tmp_path, capsys):
    """A typo in any input leaves a finished scan as it was; a correct rerun into it is refused without --force;
    with --force the new scan replaces the report and the old plots and recordings go."""
    import shutil

    _, done = scan_run
    out = tmp_path / "done"
    shutil.copytree(done, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    for argv, match in ((["--model", str(tmp_path / "typo.pt")], "no time-model checkpoint"),
                        (["--views", "2", "--method", "distance", "--compare"], "holds a complete scan"),
                        (["--top-k", "0"], "top_k"), (["--num-seeds", "0"], "num_seeds"),
                        (["--dwell", "-1"], "dwell")):
        assert main(["scan", *argv, "--out", str(out), "--quiet"]) == 2
        assert match in capsys.readouterr().err
        assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["scan", "--views", "2", "--method", "distance", "--compare", "--num-seeds", "8", "--top-k", "1",
                 "--no-simulate", "--no-reorder", "--force", "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["complete"] and list(report["methods"]) == ["distance"]
    left = {p.name for p in out.iterdir()}
    assert not any(n.startswith("scan_") for n in left), left  # the old run's recordings
    assert "profiles_closed-form.png" not in left and set(report["plots"]) <= left


def test_bad_inputs_leave_no_output_folder(tmp_path, capsys):
    for argv, match in ((["--model", "typo.pt"], "no time-model checkpoint"), (["--top-k", "0"], "top_k"),
                        (["--num-seeds", "0"], "num_seeds"), (["--dwell", "nan"], "dwell"),
                        (["--threads", "0"], "--threads"), (["--system", "nope"], "unknown system")):
        out = tmp_path / "new"
        assert main(["scan", *argv, "--out", str(out)]) == 2
        assert match in capsys.readouterr().err
        assert not out.exists(), argv


def test_summary_table_without_simulation_and_view_times_by_view(capsys):
    from warp_etaik.apps.plots import times_by_view
    from warp_etaik.apps.scan import MethodResult, format_summary, summary_rows

    a = MethodResult(name="eta-ik", toppra_total=6.0, solve_time=1.5, greedy_total=7.0, sequence_total=6.5,
                     reordered_total=6.2, executed="reordered", success=True)
    b = MethodResult(name="distance", toppra_total=8.0, solve_time=0.5, greedy_total=2009.25, sequence_total=8.5,
                     reordered_total=8.2, executed="sequence", success=True)
    rows = summary_rows({"eta-ik": a, "distance": b}, "eta-ik")
    assert "| 9.250 + 2 colliding | 8.500 |" in format_summary(rows)  # the penalty is not shown as seconds
    assert [r["time_over_main"] for r in rows] == [1.0, pytest.approx(8.0 / 6.0)]
    table = format_summary(rows)
    assert "nan" not in table and "scan time / eta-ik's" in table and "IK solve [s]" in table
    assert "max reached err [mm]" in table and "not simulated" in table
    # two methods that visit the views in other orders: bars are by view, each with its place in the order
    t, place = times_by_view([{"view": 2, "time": 1.0}, {"view": 0, "time": 2.0}, {"view": 1, "time": 3.0}], 3)
    np.testing.assert_array_equal(t, [2.0, 3.0, 1.0])
    np.testing.assert_array_equal(place, [2, 3, 1])
