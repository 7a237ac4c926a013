"""Zenoh key expressions: every builder parses back to what it was built from; nothing else parses."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from schemas import keys
from schemas.keys import KeyExprError, ParsedKey

ids = st.from_regex(r"[A-Za-z0-9_-]{1,64}", fullmatch=True)
coords = st.integers(-(2**20), 2**20)


@settings(max_examples=150, deadline=None)
@given(ids, ids, coords, coords)
def test_every_key_kind_round_trips(mission: str, agent: str, tx: int, ty: int) -> None:
    cases = {
        keys.delta(mission, agent, tx, ty): ParsedKey("delta", mission, agent, (tx, ty)),
        keys.state(mission, agent, tx, ty): ParsedKey("state", mission, agent, (tx, ty)),
        keys.status(mission, agent): ParsedKey("status", mission, agent),
        keys.proprio(mission, agent): ParsedKey("proprio", mission, agent),
        keys.agent_token(mission, agent): ParsedKey("token", mission, agent),
        keys.fused_tile(mission, tx, ty): ParsedKey("fused_tile", mission, None, (tx, ty)),
        keys.fused_applied(mission, agent): ParsedKey("fused_applied", mission, agent),
        keys.fused_updates(mission): ParsedKey("fused_updates", mission),
    }
    for key, parsed in cases.items():
        assert keys.parse(key) == parsed


def test_the_design_md_key_forms() -> None:
    assert keys.delta("m1", "scout-1", -3, 4) == "scoutmap/m1/agent/scout-1/delta/-3/4"
    assert keys.status("m1", "scout-1") == "scoutmap/m1/agent/scout-1/status"
    assert keys.state("m1", "scout-1", 0, -1) == "scoutmap/m1/agent/scout-1/state/0/-1"
    assert keys.state_all("m1", "scout-1") == "scoutmap/m1/agent/scout-1/state/**"
    assert keys.agent_token("m1", "scout-1") == "scoutmap/m1/agent/scout-1"
    assert keys.fused_tile("m1", -2, 5) == "scoutmap/m1/fused/tile/-2/5"
    assert keys.fused_tiles_all("m1") == "scoutmap/m1/fused/tile/**"
    assert keys.fused_applied("m1", "scout-1") == "scoutmap/m1/fused/applied/scout-1"
    assert keys.fused_updates("m1") == "scoutmap/m1/fused/updates"
    assert keys.proprio("m1", "scout-1") == "scoutmap/m1/agent/scout-1/proprio"


def test_wildcard_selectors() -> None:
    assert keys.all_deltas() == "scoutmap/*/agent/*/delta/*/*"
    assert keys.all_deltas("m1") == "scoutmap/m1/agent/*/delta/*/*"
    assert keys.all_status("m1") == "scoutmap/m1/agent/*/status"
    assert keys.all_agent_tokens() == "scoutmap/*/agent/*"
    assert keys.all_fused_tiles("m1") == "scoutmap/m1/fused/tile/**"
    assert keys.all_fused_applied() == "scoutmap/*/fused/applied/*"
    with pytest.raises(KeyExprError):
        keys.all_deltas("m/1")
    with pytest.raises(KeyExprError):
        keys.all_status("**")


BAD_IDS = ["", "a b", "a/b", "a*", "m" * 65, "scout\n", "\nscout", "é", "a.b", "$"]


@pytest.mark.parametrize("bad", BAD_IDS)
def test_bad_ids_are_rejected_by_every_builder(bad: str) -> None:
    builders = [
        lambda m, a: keys.delta(m, a, 0, 0), lambda m, a: keys.state(m, a, 0, 0), keys.status, keys.proprio,
        keys.agent_token, keys.fused_applied, keys.state_all,
    ]
    for build in builders:
        with pytest.raises(KeyExprError, match="must match"):
            build(bad, "scout-1")
        with pytest.raises(KeyExprError, match="must match"):
            build("m1", bad)
    for build_m in (keys.fused_updates, keys.fused_tiles_all, lambda m: keys.fused_tile(m, 0, 0)):
        with pytest.raises(KeyExprError):
            build_m(bad)
    assert keys.check_id("scout-1_A9", "agent") == "scout-1_A9"
    with pytest.raises(KeyExprError):
        keys.check_id(5, "agent")  # type: ignore[arg-type]


def test_tile_coordinates_must_be_integers_in_range() -> None:
    assert keys.delta("m", "a", np.int64(-7), np.int32(3)) == "scoutmap/m/agent/a/delta/-7/3"
    for tx in (1.7, 2.0, "3", True, None, 2**20 + 1, -(2**20) - 1):
        with pytest.raises(KeyExprError):
            keys.delta("m", "a", tx, 0)  # type: ignore[arg-type]
        with pytest.raises(KeyExprError):
            keys.fused_tile("m", 0, tx)  # type: ignore[arg-type]
    assert keys.parse(keys.state("m", "a", 2**20, -(2**20))).tile == (2**20, -(2**20))


@pytest.mark.parametrize(
    "key",
    [
        "",
        "scoutmap",
        "scoutmap/m1",
        "other/m1/agent/a/status",
        "scoutmap/m1/agent/a/status/",
        "scoutmap/m1/agent/a/status\n",
        "scoutmap/m1/agent/a\n",
        "scoutmap/m1/agent/a/delta/1",
        "scoutmap/m1/agent/a/delta/1/2/3",
        "scoutmap/m1/agent/a/delta/x/2",
        "scoutmap/m1/agent/a/delta/1.0/2",
        "scoutmap/m1/agent/a/delta/+1/2",
        "scoutmap/m1/agent/a/delta/01/2",
        "scoutmap/m1/agent/a/delta/-0/2",
        "scoutmap/m1/agent/a/delta/1048577/2",
        "scoutmap/m1/agent/a/delta/" + "9" * 5000 + "/2",
        "scoutmap/m1/agent/a/state/**",
        "scoutmap/m1/agent/*/status",
        "scoutmap/m 1/agent/a/status",
        "scoutmap/m1/fused/tile/1",
        "scoutmap/m1/fused/applied/a/b",
        "scoutmap/m1/fused/update",
        "scoutmap/" + "m" * 65 + "/fused/updates",
    ],
)
def test_parse_rejects_everything_else(key: str) -> None:
    with pytest.raises(KeyExprError):
        keys.parse(key)


def test_key_errors_are_value_errors() -> None:
    assert issubclass(KeyExprError, ValueError)
