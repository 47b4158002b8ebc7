"""mpjax.pc.summary over seeds: the markdown table's means, intervals and paired
changes (pairing by seed)."""

import numpy as np

from mpjax.metrics import intervals as I
from mpjax.pc import summary as S


def _summary(h, pos):
    return {
        "H_mean": h,
        "LCMC_mean": h / 2,
        "position_error_m": pos,
        "next_image_error": 0.01,
        "ks": [1, 2],
        "H": [h, h],
        "LCMC": [h / 2, h / 2],
    }


def test_seed_table_gives_means_intervals_and_paired_changes():
    base = {0: _summary(0.5, 0.2), 1: _summary(0.6, 0.3)}
    model = {0: _summary(0.55, 0.1), 1: _summary(0.66, 0.15)}
    text = S.seed_table([("PC", base), ("PC + PI", model)], base)
    lines = text.splitlines()
    assert lines[0].startswith("| model | seeds | H(k) mean | vs PC (%) |")
    assert len(lines) == 4
    pc, pi = (line.split(" | ") for line in lines[2:])
    assert pc[1] == "2" and pc[3] == "-"
    h = I.t_interval([0.55, 0.66])
    assert pi[2] == f"{h.mean:.4f} [{h.low:.4f}, {h.high:.4f}]"
    assert pi[3].startswith("+10.0% [+10.0, +10.0]")  # both seeds +10 %
    assert pi[7].startswith("-50.0%") and "(worse)" not in pi[7]
    absolute = S.seed_table([("PC", base), ("PC + PI", model)], base, percent=False)
    assert "| vs PC |" in absolute.splitlines()[0]
    single = S.seed_table([("PC", {0: base[0]})], None)
    assert "[" not in single and "vs PC" not in single
    mean = S.mean_summary(model)
    np.testing.assert_allclose(mean["H"], [0.605, 0.605])
    np.testing.assert_allclose(mean["position_error_m"], 0.125)
    assert "2 seeds, 95 % t interval" in S.seeds_note(2)
    assert "no interval" in S.seeds_note(1)
