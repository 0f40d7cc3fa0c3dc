"""SNR -> BER -> PER error model: textbook values, monotonicity, range."""

from __future__ import annotations

import math

import numpy as np
import pytest

from link_emulator.error_model import ber_from_snr_db, erfc, per_from_snr_db, q_function


def test_erfc_matches_math_erfc():
    x = np.linspace(-4.0, 6.0, 201)
    ref = np.array([math.erfc(v) for v in x])
    np.testing.assert_allclose(erfc(x), ref, rtol=2e-7, atol=1e-300)


def test_qpsk_ber_textbook_point():
    # BPSK/QPSK reach BER 1e-5 at Eb/N0 = 9.59 dB (Proakis); QPSK SNR = Es/N0 = Eb/N0 + 3.01 dB
    snr_db = 9.5879 + 10 * math.log10(2)
    assert float(ber_from_snr_db(snr_db, "qpsk")) == pytest.approx(1e-5, rel=0.01)
    assert float(q_function(0.0)) == pytest.approx(0.5)


@pytest.mark.parametrize("modulation", ["bpsk", "qpsk", "16qam"])
@pytest.mark.parametrize("packet_bytes", [1, 64, 1500])
def test_per_in_unit_interval_and_monotone_in_snr(modulation, packet_bytes):
    snr = np.linspace(-20.0, 40.0, 601)
    per = per_from_snr_db(snr, packet_bytes, modulation)
    assert np.all((per >= 0.0) & (per <= 1.0))
    assert np.all(np.diff(per) <= 1e-15)
    assert per[0] > 0.95 and per[-1] < 1e-9


def test_per_grows_with_packet_length_and_matches_independent_bits():
    snr = 10.0
    ber = float(ber_from_snr_db(snr, "qpsk"))
    assert float(per_from_snr_db(snr, 64, "qpsk")) == pytest.approx(1 - (1 - ber) ** 512, rel=1e-9)
    assert per_from_snr_db(snr, 256) > per_from_snr_db(snr, 64)


def test_higher_order_modulation_needs_more_snr():
    assert per_from_snr_db(12.0, 64, "16qam") > per_from_snr_db(12.0, 64, "qpsk")


@pytest.mark.parametrize("call, match", [
    (lambda: per_from_snr_db(5.0, 0), "packet_bytes must be positive"),
    (lambda: ber_from_snr_db(5.0, "8psk"), "unknown modulation '8psk'"),
])
def test_bad_input_is_one_line_error(call, match):
    with pytest.raises(ValueError, match=match):
        call()
