"""Fit collision spheres to a URDF and write (or update) the robot's data file.

Usage:
    python tools/fit_spheres.py URDF --out FILE.json [--tcp-link L] [--base-link L] [--name N]
        [--velocity V ...] [--acceleration A ...] [--jerk J ...]
        [--tolerance M] [--max-spheres-per-link N] [--package PKG=DIR ...]
    python tools/fit_spheres.py --all      # regenerate the bundled panda, ur5 and iiwa14 files

When FILE.json exists, its name, links and limits are kept unless given on the
command line; spheres, ignore_pairs, joint_names and the fit report are replaced.
A per-link quality table is printed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)

from warp_etaik._src.model import link_pairs  # noqa: E402
from warp_etaik._src.model import spheres as sph  # noqa: E402
from warp_etaik._src.model.urdf import MOVABLE_TYPES, UrdfRobot, parse_urdf  # noqa: E402

ROBOTS_DIR = os.path.join(ROOT, "assets", "robots")
DEFAULT_JERK = 500.0  # rad/s^3: the ETA-IK paper's dataset value

# The ETA-IK paper's limits (see the reference FACTS, section 2) for the bundled robots.
BUNDLED = {
    "panda": {
        "tcp_link": "panda_tcp",
        "velocity": [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61],
        "acceleration": [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0],
        "jerk": [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0],
    },
    "ur5": {
        "tcp_link": "tool0",
        "velocity": [3.15, 3.15, 3.15, 3.2, 3.2, 3.2],
        "acceleration": [5.0, 5.0, 3.0, 2.0, 2.0, 2.0],
        "jerk": [DEFAULT_JERK] * 6,
    },
    "iiwa14": {
        "tcp_link": "iiwa_link_ee",
        "velocity": [10.0] * 7,
        "acceleration": [5.0, 5.0, 3.0, 2.0, 2.0, 2.0, 2.0],
        "jerk": [DEFAULT_JERK] * 7,
    },
}
LIMIT_FIELDS = ("velocity", "acceleration", "jerk")


def actuated_joints(robot: UrdfRobot, base_link: str, tcp_link: str) -> list[str]:
    """Movable joints from ``base_link`` down to ``tcp_link``."""
    chain = robot.chain(tcp_link)
    parents = [j.parent for j in chain]
    if base_link not in parents:
        raise SystemExit(f"error: tcp link {tcp_link!r} is not below base link {base_link!r}")
    return [j.name for j in chain[parents.index(base_link) :] if j.type in MOVABLE_TYPES]


def default_tcp(robot: UrdfRobot) -> str:
    """The link at the end of the longest chain of the tree."""
    return max(robot.links, key=lambda ln: (len(robot.chain(ln)), -list(robot.links).index(ln)))


def rounded_spheres(spheres: np.ndarray) -> list[list[float]]:
    """Spheres as JSON rows: centres to 1 um, radii rounded up so the stored spheres still cover."""
    rows = []
    for x, y, z, r in np.asarray(spheres, dtype=float):
        centre = [round(float(v), 6) + 0.0 for v in (x, y, z)]  # + 0.0 turns -0.0 into 0.0
        rows.append([*centre, math.ceil((r + 1e-6) * 1e6) / 1e6])
    return rows


def resolve_limits(args, existing: dict, defaults: dict, robot: UrdfRobot, joints: list[str]) -> dict:
    """Velocity, acceleration and jerk: command line, else existing file, else defaults / URDF."""
    by_name = {j.name: j for j in robot.joints}
    fallback = {
        "velocity": [by_name[n].velocity for n in joints],
        "acceleration": None,
        "jerk": [DEFAULT_JERK] * len(joints),
    }
    out = {}
    for key in LIMIT_FIELDS:
        value = getattr(args, key, None) or existing.get(key) or defaults.get(key) or fallback[key]
        if value is None:
            raise SystemExit(f"error: no {key} limits: pass --{key} with {len(joints)} values")
        if len(value) != len(joints) or not all(math.isfinite(v) and v > 0 for v in value):
            raise SystemExit(f"error: {key} needs {len(joints)} positive finite values for {joints}, got {value}")
        out[key] = [float(v) for v in value]
    return out


def build_data(args, urdf_path: str, out_path: str, defaults: dict, keep: bool) -> tuple[dict, dict]:
    """The robot data dict and the per-link quality report (``keep``: reuse the existing file's fields)."""
    existing = load_json(out_path) if keep else {}
    package_map = dict(p.split("=", 1) for p in (args.package or []))
    robot = parse_urdf(urdf_path, package_map=package_map or None)
    base = args.base_link or existing.get("base_link") or robot.root
    tcp = args.tcp_link or existing.get("tcp_link") or defaults.get("tcp_link") or default_tcp(robot)
    for what, link in (("base", base), ("tcp", tcp)):
        if link not in robot.links:
            raise SystemExit(f"error: {what} link {link!r} is not in {urdf_path}; links are {sorted(robot.links)}")
    joints = actuated_joints(robot, base, tcp)
    limits = resolve_limits(args, existing, defaults, robot, joints)
    spheres, quality = sph.fit_robot_spheres(
        robot, tolerance=args.tolerance, max_spheres_per_link=args.max_spheres_per_link
    )
    pairs = link_pairs.adjacent_link_pairs(robot, spheres)
    data = {
        "name": args.name or existing.get("name") or robot.name,
        "urdf": os.path.relpath(os.path.abspath(urdf_path), os.path.dirname(os.path.abspath(out_path))),
        "base_link": base,
        "tcp_link": tcp,
        "joint_names": joints,
        **limits,
        "spheres": {link: rounded_spheres(s) for link, s in spheres.items()},
        "ignore_pairs": [list(p) for p in pairs],
        "fit": {
            "method": sph.FIT_METHOD,
            "version": sph.FIT_VERSION,
            "tolerance": args.tolerance,
            "max_spheres_per_link": args.max_spheres_per_link,
            "per_link": {k: {m: _round(v) for m, v in q.items()} for k, q in quality.items()},
        },
    }
    return data, quality


def _round(v):
    return round(v, 5) if isinstance(v, float) else v


def load_json(path: str) -> dict:
    if not os.path.isfile(path):
        return {}
    with open(path) as f:
        return json.load(f)


def dumps(data: dict) -> str:
    """JSON with every innermost list on one line."""
    text = json.dumps(data, indent=2)
    return re.sub(r"\[([^\[\]{}]*)\]", lambda m: "[" + re.sub(r"\s*\n\s*", " ", m.group(1)).strip() + "]", text)


def print_table(name: str, data: dict, quality: dict) -> None:
    total = sum(len(v) for v in data["spheres"].values())
    print(f"\n{name}: {total} spheres, {len(data['ignore_pairs'])} ignored pairs")
    print(f"  {'link':22s} {'spheres':>7s} {'coverage':>9s} {'over-approx':>11s} {'radius [m]':>15s}")
    for link, q in quality.items():
        r = [s[3] for s in data["spheres"][link]]
        print(
            f"  {link:22s} {q['num_spheres']:7d} {q['coverage']:9.4f} {q['over_approximation']:11.3f} "
            f"{min(r):7.4f}-{max(r):.4f}"
        )
    cov = min(q["coverage"] for q in quality.values())
    over = float(np.mean([q["over_approximation"] for q in quality.values()]))
    print(f"  {'total':22s} {sum(q['num_spheres'] for q in quality.values()):7d} {cov:9.4f} {over:11.3f}  (min, mean)")


def write(args, urdf_path: str, out_path: str, defaults: dict, keep: bool = True) -> None:
    data, quality = build_data(args, urdf_path, out_path, defaults, keep)
    os.makedirs(os.path.dirname(os.path.abspath(out_path)), exist_ok=True)
    with open(out_path, "w") as f:
        f.write(dumps(data) + "\n")
    print_table(data["name"], data, quality)
    print(f"  wrote {out_path}")


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("urdf", nargs="?", help="URDF file")
    p.add_argument("--out", help="robot data file (JSON) to write or update")
    p.add_argument("--all", action="store_true", help="regenerate the bundled robots' data files")
    p.add_argument("--name", help="robot name (default: kept, else the URDF's)")
    p.add_argument("--base-link", help="base link (default: kept, else the URDF root)")
    p.add_argument("--tcp-link", help="TCP link (default: kept, else the end of the longest chain)")
    for key, unit in (("velocity", "rad/s"), ("acceleration", "rad/s^2"), ("jerk", "rad/s^3")):
        p.add_argument(f"--{key}", type=float, nargs="+", help=f"per-joint {key} limits [{unit}]")
    p.add_argument("--tolerance", type=float, default=sph.DEFAULT_TOLERANCE, help="bulge allowed [m] (0.01)")
    p.add_argument("--max-spheres-per-link", type=int, default=sph.DEFAULT_MAX_SPHERES, help="sphere budget (12)")
    p.add_argument("--package", action="append", metavar="PKG=DIR", help="folder of a package:// package")
    args = p.parse_args(argv)
    if not args.all and not (args.urdf and args.out):
        p.error("give URDF and --out FILE.json, or --all")
    if args.all and (
        args.urdf
        or args.out
        or args.name
        or args.base_link
        or args.tcp_link
        or any(getattr(args, k) for k in LIMIT_FIELDS)
    ):
        p.error("--all takes no URDF, --out, names, links or limits (they come from the bundled defaults)")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.all:
        for name, defaults in BUNDLED.items():
            folder = os.path.join(ROBOTS_DIR, name)
            write(args, os.path.join(folder, f"{name}.urdf"), os.path.join(folder, f"{name}.json"), defaults, False)
        return 0
    write(args, args.urdf, args.out, {})
    return 0


if __name__ == "__main__":
    sys.exit(main())
