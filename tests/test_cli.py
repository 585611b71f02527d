"""The conventions every ``warp-etaik`` command shares: --version, help texts, output flags, Warp's messages."""

import argparse
import os
import subprocess
import sys

import pytest

from warp_etaik.apps.cli import build_parser, main


def _subcommands():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


def test_version(capsys):
    import warp_etaik

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"warp-etaik {warp_etaik.__version__}"


def test_every_scan_flag_has_help_and_shows_its_default():
    scan = _subcommands()["scan"]
    text = scan.format_help()
    for a in scan._actions:
        if not a.option_strings or a.default is argparse.SUPPRESS:
            continue
        assert a.help, f"{a.option_strings[0]} has no help text"
        shown = scan._get_formatter()._get_help_string(a)
        if a.nargs != 0 and a.default not in (None, False):  # a value with a default: the help shows it
            assert "default" in shown, f"{a.option_strings[0]}: {shown!r}"
    for flag, default in (("--num-seeds", "64"), ("--standoff", "0.45"), ("--dwell", "0.2"), ("--out", "scan_out"),
                          ("--compare", "distance")):
        entry = text[text.index(f"\n  {flag}") + 1 :].split("\n  -")[0]  # the flag's entry in the options list
        assert f"(default: {default})" in " ".join(entry.split()), (flag, entry)


@pytest.mark.parametrize("name", ["scan", "dataset", "train", "evaluate"])
def test_every_command_takes_the_same_output_flags(name):
    sub = _subcommands()[name]
    flags = {s for a in sub._actions for s in a.option_strings}
    assert {"--quiet", "--no-progress", "--verbose"} <= flags


def test_output_flags_mean_the_same_everywhere():
    from warp_etaik._src.core.console import show_bars, show_lines

    for name in ("scan", "dataset", "train", "evaluate"):
        p = _subcommands()[name]
        need = {"scan": [], "dataset": ["--system", "x", "--pairs", "1", "--out", "o"],
                "train": ["--data", "d", "--out", "o"], "evaluate": ["--experiment", "general"]}[name]
        assert (show_bars(p.parse_args(need)), show_lines(p.parse_args(need))) == (True, True)
        assert (show_bars(p.parse_args([*need, "--no-progress"])), show_lines(p.parse_args([*need, "--no-progress"]))) \
            == (False, True)
        assert (show_bars(p.parse_args([*need, "--quiet"])), show_lines(p.parse_args([*need, "--quiet"]))) \
            == (False, False)


def test_enable_takes_zero_or_more_values_in_scan_and_dataset():
    cmds = _subcommands()
    need = ["--system", "ur5_iiwa", "--pairs", "1", "--out", "o"]
    for p, base in ((cmds["scan"], []), (cmds["dataset"], need)):
        assert p.parse_args([*base, "--enable"]).enable == []
        assert p.parse_args([*base, "--enable", "a", "b"]).enable == ["a", "b"]
        assert p.parse_args([*base, "--enable", "a", "--enable", "b"]).enable == ["a", "b"]
        assert p.parse_args(base).enable is None


def test_warp_is_quiet_unless_verbose(tmp_path):
    """No Warp banner and no 'Module ... load' lines on a run (they break the progress bars); --verbose
    brings them back."""
    views = tmp_path / "v.json"
    views.write_text('{"views": [[0, 0, 0.45, 1, 0, 0, 0]]}')
    argv = ["scan", "--system", "dual_franka", "--views-file", str(views), "--num-seeds", "4", "--top-k", "1",
            "--no-simulate", "--no-reorder", "--method", "distance", "--compare", "--device", "cpu", "--quiet"]
    code = "import sys; from warp_etaik.apps.cli import main; sys.exit(main(sys.argv[1:]))"
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    run = subprocess.run([sys.executable, "-c", code, *argv, "--out", str(tmp_path / "a")], capture_output=True,
                         text=True, env=env, timeout=900)
    assert run.returncode == 0, run.stderr
    text = run.stdout + run.stderr
    assert "Warp 1." not in text and "Module " not in text, text
    assert "scan of 1 views" in run.stdout
    run = subprocess.run([sys.executable, "-c", code, *argv, "--verbose", "--out", str(tmp_path / "b")],
                         capture_output=True, text=True, env=env, timeout=900)
    assert run.returncode == 0, run.stderr
    assert "Module " in run.stdout + run.stderr
