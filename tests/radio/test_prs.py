"""The NR DL-PRS resource of the signal model against TS 38.211 and closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from pydantic import ValidationError

from isac_sim.radio.signal.prs import SYMBOLS, check_prs, destagger, symbol_offsets, \
    symbol_subcarriers
from isac_sim.scenario import SignalConfig

from .test_signal import _radio, _table, _ue

C = 299792458.0
ALLOWED = [(k, n) for k, ns in SYMBOLS.items() for n in ns]


def test_staggering_is_ts_38211_table_7_4_1_7_3_1():
    # the table's rows, typed in from the specification (Rel-16), for 12 symbols
    assert list(symbol_offsets(2, 12)) == [0, 1] * 6
    assert list(symbol_offsets(4, 12)) == [0, 2, 1, 3] * 3
    assert list(symbol_offsets(6, 12)) == [0, 3, 1, 4, 2, 5] * 2
    assert list(symbol_offsets(12, 12)) == [0, 6, 3, 9, 1, 7, 4, 10, 2, 8, 5, 11]
    # the RE offset shifts every symbol's comb: k = m K + ((k_offset + k') mod K)
    assert list(symbol_offsets(4, 4, re_offset=3)) == [3, 1, 0, 2]
    assert ALLOWED == [(2, 2), (2, 4), (2, 6), (2, 12), (4, 4), (4, 12), (6, 6), (6, 12),
                       (12, 12)]


@given(st.sampled_from(ALLOWED), st.integers(0, 11), st.sampled_from([12, 48, 120, 264]))
def test_every_defined_resource_covers_each_subcarrier_equally(pair, off, n_sc):
    k, n = pair
    off = off % k
    subs = symbol_subcarriers(n_sc, k, n, off)
    count = np.bincount(np.concatenate(subs), minlength=n_sc)
    assert np.all(count == n // k)                     # full band, L/K times each
    assert all(np.all(np.diff(s) == k) for s in subs)  # a comb of size K in every symbol


@pytest.mark.parametrize("k, n, off, field", [(4, 2, 0, "symbols"), (6, 4, 0, "symbols"),
                                              (12, 6, 0, "symbols"), (2, 2, 2, "re_offset"),
                                              (3, 12, 0, "comb_size")])
def test_undefined_resources_are_errors_naming_the_field(k, n, off, field):
    with pytest.raises(ValueError, match=f"prs.{field}"):
        check_prs(k, n, off)


def test_prs_and_a_pilot_comb_together_are_an_error():
    with pytest.raises(ValidationError, match="pilot_comb: 2 together with"):
        SignalConfig(prs=dict(comb_size=2, symbols=2), pilot_comb=2)


def test_destagger_keeps_unit_noise_and_adds_the_symbols_energy():
    rng = np.random.default_rng(0)
    N, k, n = 48, 4, 12
    subs = symbol_subcarriers(N, k, n)
    a = 0.7 * np.exp(1j * np.linspace(0, 3, N))         # a per-RE amplitude per subcarrier
    L = 4000

    def pairs():
        for s in subs:
            noise = (rng.standard_normal((L, len(s))) + 1j * rng.standard_normal((L, len(s))))
            yield a[s][None] + noise / np.sqrt(2), s

    y = destagger(pairs(), N)
    assert y.shape == (L, N)
    np.testing.assert_allclose(y.mean(0), a * np.sqrt(n // k), rtol=0, atol=0.05)
    assert np.var(y - y.mean(0), axis=0).mean() == pytest.approx(1.0, abs=0.03)


def test_signal_model_with_prs_sees_the_whole_symbol_delay_range_and_its_energy():
    """Comb 4 alone sees delays modulo N / (4 B) (320 ns here, 96 m): a UE 150 m away would
    alias, which the model refuses as bad input. The PRS resource of comb 4 over 12 symbols
    de-staggers to comb 1 (1.28 us), so the same link is measured right, at 12 symbols'
    energy: its SNR is 10 log10(12) = 10.8 dB above the one-symbol comb-1 grid's."""
    from isac_sim.geometry.errors import InputError
    from isac_sim.radio.signal.model import measure_signal as one

    ue = np.array([[150.0, 5.0, 1.5], [140.0, -10.0, 1.5], [160.0, 0.0, 1.5]])
    tab = _table(ue, los_db=-112.0)
    true_tau = np.linalg.norm(ue[:, None] - tab.bs_pos_m[None], axis=-1) / C
    assert np.any(true_tau > 128 / (4 * 100e6))          # beyond comb 4's range
    with pytest.raises(InputError, match="unambiguous delay window"):
        one(tab, _radio(pilot_comb=4), np.random.default_rng(1))
    full = one(tab, _radio(), np.random.default_rng(1))
    prs = one(tab, _radio(prs=dict(comb_size=4, symbols=12)), np.random.default_rng(1))
    assert full.valid.all() and prs.valid.all()
    assert np.all(np.abs(prs.toa_s - true_tau) * C < 0.1)
    assert np.median(prs.snr_db - full.snr_db) == pytest.approx(10 * np.log10(12), abs=0.5)
    # the reported ToA std follows: sqrt(12) smaller
    assert np.median(full.std_toa_s / prs.std_toa_s) == pytest.approx(np.sqrt(12), rel=0.1)


def test_geometric_model_counts_the_resource_energy():
    from isac_sim.radio.geometric import GeometricModel
    from isac_sim.scenario import RadioConfig

    from .test_signal import BS

    ue = _ue(5)
    tab = _table(ue, los_db=-112.0)
    base = dict(base_stations=BS, bandwidth_hz=100e6, num_subcarriers=128)
    one = GeometricModel(RadioConfig(**base))(tab, np.random.default_rng(0))
    res = GeometricModel(RadioConfig(**base, measurement=dict(
        signal=dict(prs=dict(comb_size=2, symbols=6)))))(tab, np.random.default_rng(0))
    np.testing.assert_allclose(res.snr_db - one.snr_db, 10 * np.log10(6), atol=1e-9)


def test_phase_noise_runs_continuously_over_the_resource():
    """One Wiener process over the resource's symbols: the de-staggered estimate combines
    symbols whose common phase has drifted (no CPE tracking), which costs SNR but keeps the
    first path; the same seed gives the same numbers."""
    from isac_sim.radio.signal.model import measure_signal

    ue = _ue(20)
    tab = _table(ue, los_db=-95.0)
    radio = _radio(prs=dict(comb_size=2, symbols=4), phase_noise_linewidth_hz=2e3)
    a = measure_signal(tab, radio, np.random.default_rng(3))
    b = measure_signal(tab, radio, np.random.default_rng(3))
    clean = measure_signal(tab, _radio(prs=dict(comb_size=2, symbols=4)),
                           np.random.default_rng(3))
    np.testing.assert_array_equal(a.toa_s, b.toa_s)
    assert a.valid.all()
    assert np.median(a.snr_db) < np.median(clean.snr_db) - 6
    true_tau = np.linalg.norm(ue[:, None] - tab.bs_pos_m[None], axis=-1) / C
    assert np.max(np.abs(a.toa_s - true_tau)) < 0.05 / 100e6


def test_an_undefined_prs_resource_is_a_one_line_exit_2(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import yaml

    root = Path(__file__).resolve().parents[2]
    data = yaml.safe_load((root / "scenes" / "default_signal.yaml").read_text())
    data["radio"]["measurement"]["signal"].pop("pilot_comb", None)
    data["radio"]["measurement"]["signal"]["prs"] = {"comb_size": 6, "symbols": 4}
    f = tmp_path / "s.yaml"
    f.write_text(yaml.safe_dump(data))
    r = subprocess.run([sys.executable, "-m", "isac_sim.cli", "validate", str(f)],
                       capture_output=True, text=True, cwd=root, timeout=300)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert "prs.symbols" in r.stderr and "[6, 12]" in r.stderr
