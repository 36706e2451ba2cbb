"""Fuzzing (issue 15): 200 seeded random valid parameter sets (5 structures) across
projections, profiles, noise modes, blends, skins, deformations and emission kinds, each
written through mi.traverse and rendered at 3×3 pixels: every image finite, W in range,
no exception but the skin's named fold refusal.  ``benchmarks/bench_fuzz.py`` runs the
same harness on ≥ 1000 sets and writes its counts to benchmarks/RESULTS.md."""

from fuzzing import run


def test_fuzzed_parameter_sets_render_finite_images():
    # densities up to 20 (the benchmark goes to 300): a global majorant of 300 costs
    # thousands of null collisions per ray, seconds per set on two cores
    counts = run(seed=15, structures=5, sets_per_structure=40, res=3, spp=1, grids=(0, 4),
                 w_every=4, max_density=20.0)
    assert counts.sets == 200
    assert counts.ok, (counts.non_finite_images, counts.w_out_of_range,
                       dict(counts.exceptions), counts.failures[:3])
    assert sum(counts.refused.values()) < counts.sets // 4     # most sets do render
