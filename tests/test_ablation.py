"""The reference-level ablation separates the two methods on stairs and stones."""

from __future__ import annotations

from torchref.ablation import reference_ablation
from torchref.terrain.generator import TerrainType


def test_ablation_rows_show_the_modification_matters():
    kinds = (TerrainType.FLAT, TerrainType.STAIRS_UP, TerrainType.STONES)
    rows = reference_ablation(kinds, num_steps=400, num_levels=2, num_phases=8)
    assert [(r.terrain, r.method) for r in rows] == [
        (k.name.lower(), m) for k in kinds for m in ("unMod-Ref", "Ours")
    ]
    by = {(r.terrain, r.method): r for r in rows}
    for kind in ("flat", "stairs_up", "stones"):
        ours = by[(kind, "Ours")]
        assert ours.penetration_max_m <= 1e-3
        assert ours.invalid_foothold_fraction == 0.0
    # Flat ground: both methods are the same reference.
    assert by[("flat", "unMod-Ref")] == by[("flat", "Ours")].__class__(
        **{**by[("flat", "Ours")].__dict__, "method": "unMod-Ref"}
    )
    assert by[("stairs_up", "unMod-Ref")].penetrating_fraction > 0.1
    assert by[("stairs_up", "unMod-Ref")].invalid_foothold_fraction > 0.2
    assert by[("stones", "unMod-Ref")].invalid_foothold_fraction > 0.2
