"""Fuzz the CAN codecs: any bytes or text in, a value or None out, never an exception."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from agrihil.drivers.canopen_motor import cia402
from agrihil.drivers.canopen_motor.bridges import slcan_decode, socketcand_parse_send


@settings(max_examples=120, deadline=None)
@given(st.lists(st.integers(0, 0xFFFF), max_size=40))
def test_state_machine_only_reaches_states_controlwords_allow(cws):
    sm = cia402.StateMachine()
    for cw in cws:
        before = sm.state
        after = sm.apply(cw)
        assert isinstance(after, cia402.State)
        if after == cia402.State.OPERATION_ENABLED and before != after:
            assert before in (cia402.State.SWITCHED_ON, cia402.State.QUICK_STOP_ACTIVE)
            assert cia402.decode_controlword(cw) == cia402.Command.ENABLE_OPERATION
        assert cia402.decode_statusword(cia402.encode_statusword(after)) == after


@settings(max_examples=120, deadline=None)
@given(st.binary(max_size=12))
def test_emcy_decoder_total(data):
    e = cia402.decode_emcy(data)
    assert (e is None) == (len(data) < 3)
    if e is not None:
        assert isinstance(str(e), str) and 0 <= e.code <= 0xFFFF


@settings(max_examples=120, deadline=None)
@given(st.text(max_size=30))
def test_bridge_parsers_total(text):
    for line in (text, "t" + text, "T" + text):
        m = slcan_decode(line) if line else None
        assert m is None or len(m.data) <= 8
    m = socketcand_parse_send(f"< send {text} >")
    assert m is None or len(m.data) <= 8
