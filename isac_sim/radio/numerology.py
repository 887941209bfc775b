"""NR numerology: subcarrier spacing and resource blocks that fit a channel bandwidth.

``radio.numerology`` sets the subcarrier spacing ``SCS = 15 kHz * 2^mu`` and the number of
subcarriers ``12 N_RB`` of an NR carrier of the given channel bandwidth, with ``N_RB`` the
maximum transmission bandwidth configuration of 3GPP (the rest of the channel is guard band),
so the simulated OFDM grid is one a base station could transmit:

* FR1 (410 MHz - 7.125 GHz): TS 38.101-1 Table 5.3.2-1;
* FR2-1 (24.25 - 52.6 GHz): TS 38.101-2 Table 5.3.2-1;
* FR2-2 (52.6 - 71 GHz, Rel-17): TS 38.101-2 Table 5.3.2-1 (480 and 960 kHz SCS).

The occupied bandwidth is ``12 N_RB SCS`` (``radio.bandwidth_hz``; e.g. 380.16 MHz of a
400 MHz FR2 channel at 120 kHz). Above 71 GHz no 3GPP numerology exists yet; the sub-THz
preset carries FR2-2's largest numerology (960 kHz, 148 RB in 2 GHz) there, as a research
preset (wide subcarriers keep phase noise in check), not a 3GPP configuration.
"""

from __future__ import annotations

from dataclasses import dataclass

#: N_RB by (range, SCS kHz) and channel bandwidth [MHz]: the tables named in the docstring.
N_RB = {
    ("FR1", 15): {5: 25, 10: 52, 15: 79, 20: 106, 25: 133, 30: 160, 40: 216, 50: 270},
    ("FR1", 30): {5: 11, 10: 24, 15: 38, 20: 51, 25: 65, 30: 78, 40: 106, 50: 133, 60: 162,
                  70: 189, 80: 217, 90: 245, 100: 273},
    ("FR1", 60): {10: 11, 15: 18, 20: 24, 25: 31, 30: 38, 40: 51, 50: 65, 60: 79, 70: 93,
                  80: 107, 90: 121, 100: 135},
    ("FR2-1", 60): {50: 66, 100: 132, 200: 264},
    ("FR2-1", 120): {50: 32, 100: 66, 200: 132, 400: 264},
    ("FR2-2", 120): {100: 66, 400: 264},
    ("FR2-2", 480): {400: 66, 800: 124, 1600: 248},
    ("FR2-2", 960): {400: 33, 800: 62, 1600: 124, 2000: 148},
}

#: Frequency ranges [Hz] of the tables.
RANGES = {"FR1": (410e6, 7.125e9), "FR2-1": (24.25e9, 52.6e9), "FR2-2": (52.6e9, 71e9)}


@dataclass(frozen=True)
class Preset:
    """A named numerology: ``scs_khz``, ``channel_bandwidth_mhz`` and the table it comes from
    (``table``: a key of :data:`N_RB`); ``note`` where it is not a 3GPP configuration."""

    scs_khz: int
    channel_bandwidth_mhz: int
    table: str
    note: str = ""


PRESETS = {
    "fr1_30khz_100mhz": Preset(30, 100, "FR1"),
    "fr2_120khz_100mhz": Preset(120, 100, "FR2-1"),
    "fr2_120khz_400mhz": Preset(120, 400, "FR2-1"),
    "fr2_2_960khz_2000mhz": Preset(960, 2000, "FR2-2"),
    "subthz_960khz_2000mhz": Preset(960, 2000, "FR2-2",
                                    "FR2-2's largest numerology used above 71 GHz (research)"),
}


@dataclass(frozen=True)
class Carrier:
    """An NR carrier: ``n_rb`` resource blocks of 12 subcarriers at ``scs_hz``;
    ``num_subcarriers = 12 n_rb``, occupied ``bandwidth_hz = num_subcarriers * scs_hz``,
    within ``channel_bandwidth_hz``."""

    scs_hz: float
    n_rb: int
    channel_bandwidth_hz: float

    @property
    def num_subcarriers(self) -> int:
        return 12 * self.n_rb

    @property
    def bandwidth_hz(self) -> float:
        return self.num_subcarriers * self.scs_hz


def frequency_range(frequency_hz: float) -> str | None:
    """Return the 3GPP range (``FR1``, ``FR2-1``, ``FR2-2``) of a carrier, None outside them."""
    for name, (lo, hi) in RANGES.items():
        if lo <= frequency_hz <= hi:
            return name
    return None


def nr_carrier(scs_khz: float, channel_bandwidth_mhz: float, frequency_hz: float, *,
               preset: str | None = None) -> Carrier:
    """Return the :class:`Carrier` of an SCS and channel bandwidth at ``frequency_hz``.

    The table is the carrier's frequency range's; a ``preset`` may name its own (the sub-THz
    one). Raises ``ValueError("radio.numerology...: ... (fix: ...)")`` for a combination no
    table has."""
    if preset is not None:
        if preset not in PRESETS:
            raise ValueError(f"radio.numerology.preset: {preset!r} is not known "
                             f"(fix: use one of {', '.join(sorted(PRESETS))})")
        p = PRESETS[preset]
        scs_khz, channel_bandwidth_mhz, table = p.scs_khz, p.channel_bandwidth_mhz, p.table
        if not p.note and frequency_range(frequency_hz) != table:
            raise ValueError(f"radio.numerology.preset: {preset} is an {table} numerology, the "
                             f"carrier {frequency_hz / 1e9:g} GHz is not in {table} (fix: pick a "
                             "preset of the carrier's range or set scs_khz and "
                             "channel_bandwidth_mhz)")
    else:
        table = frequency_range(frequency_hz)
        if table is None:
            raise ValueError(f"radio.numerology: no 3GPP numerology at {frequency_hz / 1e9:g} GHz "
                             "(fix: use preset: subthz_960khz_2000mhz, or set bandwidth_hz and "
                             "num_subcarriers without numerology)")
    key = (table, int(round(scs_khz)))
    if key not in N_RB or abs(scs_khz - key[1]) > 1e-9:
        scs = sorted(k[1] for k in N_RB if k[0] == table)
        raise ValueError(f"radio.numerology.scs_khz: {scs_khz:g} kHz is not an {table} "
                         f"subcarrier spacing (fix: use one of {scs})")
    bws = N_RB[key]
    bw = int(round(channel_bandwidth_mhz))
    if bw not in bws or abs(channel_bandwidth_mhz - bw) > 1e-9:
        raise ValueError(f"radio.numerology.channel_bandwidth_mhz: {channel_bandwidth_mhz:g} MHz "
                         f"has no resource-block count at {key[1]} kHz in {table} (fix: use one "
                         f"of {sorted(bws)} MHz)")
    return Carrier(key[1] * 1e3, bws[bw], bw * 1e6)
