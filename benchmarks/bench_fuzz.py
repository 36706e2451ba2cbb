"""Fuzz counts (issue 15): ≥ 1000 seeded random valid parameter sets across projections,
profiles, noise modes, blends, skins, deformations and emission kinds, each written
through mi.traverse and rendered (4×4, 2 spp, hypertexture_volpath), W checked at 256
random points of every set.  Writes its section of benchmarks/RESULTS.md: sets, non-finite
images, W out of range, named refusals and exceptions by type (the harness is
tests/fuzzing.py, the suite's tests/test_fuzz.py runs 200 sets of it).

    python benchmarks/bench_fuzz.py [--structures 40] [--sets 26] [--seed 2026]
"""

from __future__ import annotations

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(HERE), "tests"))
sys.path.insert(0, HERE)

import mitsuba as mi  # noqa: E402

import mi_hypertex  # noqa: E402,F401
from common import command_line, machine_info, machine_markdown, markdown_table, \
    write_section  # noqa: E402
from fuzzing import run  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--structures", type=int, default=40)
    p.add_argument("--sets", type=int, default=26, help="parameter sets per structure")
    p.add_argument("--seed", type=int, default=2026)
    p.add_argument("--no-write", action="store_true", help="print, do not touch RESULTS.md")
    args = p.parse_args(argv)
    c = run(args.seed, args.structures, args.sets, res=4, spp=2, grids=(0, 8, 16))
    rows = [["structures (loaded scenes)", c.structures],
            ["parameter sets (rendered + W checked)", c.sets]]
    rows += [[f"structures: {k}", v] for k, v in sorted(c.kinds.items())]
    rows += [["images with NaN/Inf", c.non_finite_images],
             ["sets with W out of range", c.w_out_of_range]]
    rows += [[f"refused by name: {k}", v] for k, v in sorted(c.refused.items())]
    rows += [[f"exception {k}", v] for k, v in sorted(c.exceptions.items())] or \
        [["exceptions", 0]]
    rows.append(["seconds (whole run)", round(c.seconds, 1)])
    body = (f"## Fuzzing valid parameter sets (`bench_fuzz.py`)\n\n"
            f"Command: `{command_line()}` (variant {mi.variant()})\n\n"
            f"{machine_markdown(machine_info())}\n\n"
            + markdown_table(["what", "count"], rows) + "\n")
    if c.failures:
        body += "\nFirst failures:\n\n" + "\n".join(
            f"- {what}: `{medium}` with `{values}`" for medium, values, what in c.failures[:5])
    print(body)
    if not args.no_write:
        write_section("bench_fuzz", body)
    return 0 if c.ok else 1


if __name__ == "__main__":
    sys.exit(main())
