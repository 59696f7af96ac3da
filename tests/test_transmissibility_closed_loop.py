"""The transmissibility of eq. (10) against the closed loop assembled as a block diagram.

hm.transmissibility and hm.sensitivity evaluate T = (I + P2 C_FB)^-1 (P1 + P2 C_FF) from
the blocks' frequency responses. Here python-control wires the state-space blocks as the
loop of Fig. 2 by signal names (a1 = P1 a0 + P2 u, u = C_FF a0 - C_FB a1), solves the
algebraic loop itself, and evaluates the closed loop's frequency response: a sign or an
order mistake in the formula (I - P2 C_FB, C_FB P2, P2 C_FF on the wrong side) fails here,
where the relative claims of the other tests compute both sides through the same function.
"""
import numpy as np
import pytest

import hardmount as hm
from conftest import A_HZ, rel_err

ct = pytest.importorskip("control")


def _names(prefix, n):
    return [f"{prefix}[{i}]" for i in range(n)]


def _block(sys, inputs, outputs):
    return ct.ss(sys.A, sys.B, sys.C, sys.D, inputs=_names(inputs, sys.n_inputs),
                 outputs=_names(outputs, sys.n_outputs))


def _closed_loop(P1, P2, C_FB=None, C_FF=None):
    """a0 -> a1 of the loop, assembled by python-control from the blocks' state spaces."""
    n = P1.n_outputs
    blocks = [_block(P1, "a0", "y1"), _block(P2, "u", "y2"),
              ct.summing_junction(inputs=["y1", "y2"], output="a1", dimension=n)]
    terms = []
    if C_FB is not None:
        blocks.append(_block(C_FB.ss(), "a1", "ufb"))
        terms.append("-ufb")
    if C_FF is not None:
        blocks.append(_block(C_FF.ss(), "a0", "uff"))
        terms.append("uff")
    blocks.append(ct.summing_junction(inputs=terms, output="u", dimension=P2.n_inputs))
    return ct.interconnect(blocks, inplist=_names("a0", P1.n_inputs),
                           outlist=_names("a1", n))


def _response(sys, freq_hz):
    resp = sys.frequency_response(2 * np.pi * np.asarray(freq_hz))
    return np.asarray(resp.complex).reshape(sys.noutputs, sys.ninputs, len(freq_hz))


@pytest.fixture(scope="module")
def loop(flexible12):
    m = flexible12
    return (hm.primary_path_ss(m), hm.secondary_path_ss(m), hm.SkyhookFeedback.for_model(m),
            # a 10 % parameter error: T is not a cancellation residual, digits survive
            hm.ApproximateFeedforward.for_model(m, A_HZ, 3, rel_error=-0.1))


@pytest.fixture(scope="module")
def freq():
    return hm.log_frequencies(0.1, 3000.0, 120)


@pytest.mark.parametrize("closed", ["feedback", "feedback + feedforward", "feedforward"])
def test_transmissibility_is_the_closed_loop_frequency_response(loop, freq, closed):
    P1, P2, fb, ff = loop
    C_FB = fb if "feedback" in closed else None
    C_FF = ff if "feedforward" in closed else None
    want = _response(_closed_loop(P1, P2, C_FB, C_FF), freq)
    got = hm.transmissibility(P1, P2, freq, C_FB=C_FB, C_FF=C_FF).response
    assert rel_err(got, want) < 1e-8
    # the loop does something: a flipped feedback sign would not be a rounding error
    if C_FB is not None:
        assert rel_err(P1.freqresp(freq), want) > 0.1


def test_sensitivity_is_the_closed_loop_from_an_output_disturbance(loop, freq):
    """S_FB = (I + P2 C_FB)^-1 is the map from a disturbance added to a1 to a1."""
    P1, P2, fb, _ = loop
    n = P2.n_outputs
    blocks = [_block(P2, "u", "y2"), _block(fb.ss(), "a1", "ufb"),
              ct.summing_junction(inputs=["d", "y2"], output="a1", dimension=n),
              ct.summing_junction(inputs=["-ufb"], output="u", dimension=P2.n_inputs)]
    S = ct.interconnect(blocks, inplist=_names("d", n), outlist=_names("a1", n))
    want = _response(S, freq)
    assert rel_err(hm.sensitivity(P2, fb, freq).response, want) < 1e-8
