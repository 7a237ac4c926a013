"""Zenoh authentication and access control of ``fusion-server --auth`` (docs/security.md "Zenoh").

The policy itself (``fusion_server.zenoh_acl``) is checked by Zenoh's own key-expression inclusion, the
relation its access control matches rules by; the rest runs a real in-process router: the fusion
service with ``--auth``, real scouts (:class:`agent.node.AgentNode`) and raw client sessions that try
what a scout with valid credentials must not be able to do.
"""

from __future__ import annotations

import json
import logging
import string
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh
from hypothesis import given, settings
from hypothesis import strategies as st
from polling import wait_for
from zenoh_lock import SERVER_USER, Lock

from agent.errors import SettingsError as AgentSettingsError
from agent.grid import LocalGrid, merge_grids
from agent.node import AgentNode
from agent.settings import AgentSettings
from fusion_server import cli
from fusion_server.auth_file import load_auth_file
from fusion_server.errors import SettingsError
from fusion_server.service import FusionService
from fusion_server.settings import FusionSettings
from fusion_server.zenoh_acl import (
    Roles,
    access_control,
    scout_rules,
    server_rules,
    users_dictionary,
    write_private,
    zenohd_config,
)
from schemas import codec, keys
from schemas.limits import STATS_LAYERS
from schemas.messages import AgentStatus, Pose, TileDelta, TileState, Twist
from schemas.testing import assert_tile_close
from schemas.zenoh_config import (
    Credentials,
    TlsFiles,
    ZenohSecurity,
    ZenohSecurityError,
    read_password,
    zenoh_config_json,
)

MISSION = "sec"
AGENTS = ("scout-1", "scout-2")
_ID_CHARS = string.ascii_letters + string.digits + "_-"
agent_ids = st.text(alphabet=_ID_CHARS, min_size=1, max_size=12)


def other_scouts_keys(agent: str) -> list[str]:
    """Every concrete key that names ``agent`` (what another scout must never write or answer)."""
    return [keys.delta(MISSION, agent, 0, -1), keys.status(MISSION, agent), keys.state(MISSION, agent, 3, 4),
            keys.agent_token(MISSION, agent), keys.proprio(MISSION, agent)]


def included(rule_kes: list[str], key: str) -> bool:
    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(r).includes(k) for r in rule_kes)


def rules_for(rules: list[dict[str, object]], flow: str, message: str) -> list[str]:
    return [ke for r in rules if flow in r["flows"] and message in r["messages"]  # type: ignore[operator]
            for ke in r["key_exprs"]]  # type: ignore[attr-defined]


# ---- the policy, by Zenoh's own inclusion --------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(a=agent_ids, b=agent_ids)
def test_a_scouts_rules_cover_its_own_keys_and_never_another_scouts(a: str, b: str) -> None:
    rules = scout_rules(a)
    for message in ("put", "reply", "declare_queryable", "liveliness_token"):
        allowed = rules_for(rules, "ingress", message)
        for key in other_scouts_keys(a):
            assert included(allowed, key), (message, key)
        if b != a:
            for key in other_scouts_keys(b):
                assert not included(allowed, key), (message, key)
    queries = rules_for(rules, "ingress", "query")
    assert included(queries, keys.fused_task(MISSION, a)) and included(queries, keys.fused_applied(MISSION, a))
    assert included(queries, keys.fused_tile(MISSION, -3, 7))
    if b != a:
        assert not included(queries, keys.fused_task(MISSION, b))
        assert not included(queries, keys.fused_applied(MISSION, b))
        assert not included(rules_for(rules, "egress", "query"), keys.state(MISSION, b, 0, 0))
        assert not included(rules_for(rules, "ingress", "declare_subscriber"), keys.proprio(MISSION, b))
    # what a scout receives: the server's state queries, fused updates and replies
    assert included(rules_for(rules, "egress", "query"), keys.state(MISSION, a, 1, 1))
    assert included(rules_for(rules, "egress", "put"), keys.fused_updates(MISSION))
    assert included(rules_for(rules, "egress", "reply"), keys.fused_applied(MISSION, a))


def test_roles_and_policy_shape() -> None:
    roles = Roles.of(["scout-1", "scout-2", SERVER_USER], servers=[SERVER_USER])
    assert roles.scouts == ("scout-1", "scout-2") and roles.servers == (SERVER_USER,)
    acl = access_control(roles)
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
    ids = [r["id"] for r in acl["rules"]]
    assert len(ids) == len(set(ids))
    assert {p["subjects"][0] for p in acl["policies"]} == {s["id"] for s in acl["subjects"]}
    server = server_rules(SERVER_USER)
    assert included(rules_for(server, "ingress", "declare_subscriber"), keys.all_deltas())
    assert included(rules_for(server, "ingress", "query"), keys.state(MISSION, "scout-9", 0, 0))
    with pytest.raises(SettingsError, match="not in the auth file"):
        Roles.of(["scout-1"], servers=["ghost"])


def test_zenohd_config_of_a_mesh_router(tmp_path: Path) -> None:
    lock = Lock.make(tmp_path / "lock", ["scout-1", "router-edge"], locked=True)
    auth = load_auth_file(lock.auth_file)  # type: ignore[arg-type]
    tls = TlsFiles(cert=tmp_path / "r.pem", key=tmp_path / "r.key", ca=tmp_path / "ca.pem", mtls=True)
    cfg = zenohd_config(auth, tmp_path / "users", servers=[SERVER_USER], routers=["router-edge"],
                        router_cns=["scoutmap-router"], listen=["tcp/0.0.0.0:7447"],
                        connect=["tls/core:7448"], dial_as="router-edge", tls=tls)
    usrpwd = cfg["transport"]["auth"]["usrpwd"]
    assert usrpwd["user"] == "router-edge" and usrpwd["password"] == lock.passwords["router-edge"]
    link = cfg["transport"]["link"]["tls"]
    assert link["enable_mtls"] is True and link["connect_certificate"] == str(tls.cert)
    acl = cfg["access_control"]
    by_cn = [s for s in acl["subjects"] if "cert_common_names" in s]
    assert by_cn == [{"id": "router-certs", "cert_common_names": ["scoutmap-router"]}]
    (rule,) = [r for r in acl["rules"] if r["id"] == "router-certs"]
    assert set(rule["flows"]) == {"ingress", "egress"} and rule["key_exprs"] == ["scoutmap/**"]
    zenoh.Config.from_json5(json.dumps(cfg))  # Zenoh accepts every key
    with pytest.raises(SettingsError, match="not in the auth file"):
        zenohd_config(auth, tmp_path / "users", servers=[SERVER_USER], dial_as="router-ghost")


# ---- secrets: files, never flags, never in messages ---------------------------------------------------

def test_password_files(tmp_path: Path) -> None:
    single = tmp_path / "single"
    single.write_text("p@ss:with:colons\n", encoding="utf-8")
    assert read_password(single, "scout-1") == "p@ss:with:colons"
    lines = tmp_path / "lines"
    lines.write_text("scout-1:pw-one\nscout-2:pw-two\n", encoding="utf-8")
    assert read_password(lines, "scout-2") == "pw-two"
    only_other = tmp_path / "other"
    only_other.write_text("scout-2:pw-two\n", encoding="utf-8")
    with pytest.raises(ZenohSecurityError, match="no password for user 'scout-1'") as err:
        read_password(only_other, "scout-1")
    assert "pw-two" not in str(err.value)
    with pytest.raises(ZenohSecurityError, match="is empty"):
        (tmp_path / "empty").write_text("\n", encoding="utf-8")
        read_password(tmp_path / "empty", "scout-1")
    with pytest.raises(ZenohSecurityError, match="missing"):
        read_password(tmp_path / "missing", "scout-1")
    assert "pw-one" not in repr(Credentials("scout-1", "pw-one"))


def test_settings_refuse_options_that_cannot_work(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="tls_cert and tls_key"):
        ZenohSecurity(tls_cert=tmp_path / "c.pem")
    with pytest.raises(ValueError, match="tls_mtls needs tls_ca"):
        ZenohSecurity(tls_mtls=True)
    with pytest.raises(ZenohSecurityError, match="without zenoh_password_file"):
        ZenohSecurity(zenoh_user="fusion").credentials()
    with pytest.raises(ValueError, match="must be the agent name"):
        AgentSettings.explicit(agent="scout-1", zenoh_user="scout-2")
    client_without_cert = AgentSettings.explicit(agent="scout-1", tls_ca=tmp_path / "ca.pem", tls_mtls=True,
                                                 connect=["tls/127.0.0.1:7447"])
    with pytest.raises(AgentSettingsError, match="tls_mtls on a connecting session needs tls_cert"):
        AgentNode(client_without_cert, LocalGrid("mission", "scout-1", epoch=1)).open()


def test_config_sections_are_accepted_by_zenoh(tmp_path: Path) -> None:
    text = zenoh_config_json("router", listen=["tcp/127.0.0.1:0"], connect=["tcp/127.0.0.1:1"],
                             credentials=Credentials("fusion", "pw"), users_file=tmp_path / "users",
                             access_control=access_control(Roles.of(["scout-1"])))
    cfg = zenoh.Config.from_json5(text)
    assert json.loads(cfg.get_json("transport/auth/usrpwd/user")) == "fusion"
    assert json.loads(cfg.get_json("access_control/default_permission")) == "deny"


def test_fusion_server_rejects_a_bad_auth_file_without_showing_secrets(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "auth.toml"
    bad.write_text('[zenoh.users]\n"not an id!" = "hunter2-secret"\n', encoding="utf-8")
    assert cli.main(["--auth", str(bad), "--db", str(tmp_path / "x.sqlite")]) == cli.EXIT_USAGE
    err = capsys.readouterr().err
    assert "auth file" in err and "hunter2-secret" not in err
    empty = tmp_path / "empty.toml"
    empty.write_text("[rest]\npublic_read = true\n", encoding="utf-8")
    assert cli.main(["--auth", str(empty), "--db", str(tmp_path / "x.sqlite")]) == cli.EXIT_USAGE
    assert "[zenoh.users] is empty" in capsys.readouterr().err


# ---- a real locked router ------------------------------------------------------------------------------

@pytest.fixture
def lock(tmp_path: Path) -> Lock:
    return Lock.make(tmp_path / "lock", AGENTS, locked=True)


@pytest.fixture
def service(free_endpoint: str, tmp_path: Path, lock: Lock) -> Iterator[FusionService]:
    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "fusion.sqlite", commit_interval_s=0.05,
                              resync_min_interval_s=0.1, **lock.server())
    with FusionService(settings) as svc:
        yield svc


def scout_node(endpoint: str, agent: str, grid: LocalGrid, lock: Lock, **extra: object) -> AgentNode:
    settings = AgentSettings(mission=MISSION, agent=agent, connect=[endpoint], status_period_s=0.2,
                             flush_timeout_s=10.0, **{**lock.scout(), **extra})  # type: ignore[arg-type]
    return AgentNode(settings, grid)


def observe(grid: LocalGrid, seed: int, n: int = 30) -> None:
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(-6.0, 6.0, n), rng.uniform(-6.0, 6.0, n)
    for layer in STATS_LAYERS:
        grid.add_stats(layer, x, y, rng.normal(0.5, 0.1, n), 1.0)
    grid.add_slip(x, y, rng.integers(0, 3, n), rng.integers(0, 2, n), 1.0)


def test_wrong_password_unknown_user_and_no_credentials_are_refused(
        service: FusionService, free_endpoint: str, lock: Lock, tmp_path: Path) -> None:
    wrong = write_private(tmp_path / "wrong", "scout-1:not-the-password\n")
    node = scout_node(free_endpoint, "scout-1", LocalGrid(MISSION, "scout-1", epoch=1), lock,
                      zenoh_password_file=wrong)
    with pytest.raises(AgentSettingsError, match="cannot connect") as err:
        node.open()
    assert lock.passwords["scout-1"] not in str(err.value)
    for credentials in (None, Credentials("scout-9", "whatever"), Credentials("scout-2", lock.passwords["scout-1"])):
        cfg = zenoh.Config.from_json5(zenoh_config_json("client", connect=[free_endpoint], credentials=credentials))
        with pytest.raises(zenoh.ZError), zenoh.open(cfg):
            pass
    with zenoh.open(lock.client(free_endpoint, "scout-1")):  # the right one is let in
        pass


def test_a_scout_with_valid_credentials_cannot_write_declare_or_answer_for_another(
        service: FusionService, free_endpoint: str, lock: Lock) -> None:
    """scout-1 (authenticated) puts a delta and a status under scout-2's keys, declares scout-2's
    liveliness token and a queryable on scout-2's states that answers with forged tiles, and puts a delta
    on its own key that claims to be scout-2's. scout-2 itself drops every delta it publishes, so all of
    its map must come through its state queryable: the fused map ends equal to scout-2's real grid."""
    forged_grid = LocalGrid(MISSION, "scout-2", epoch=99)
    observe(forged_grid, seed=1)
    delta = forged_grid.take_deltas()[0]
    forged_delta = codec.encode(delta)
    forged = [(tx, ty, codec.encode(state)) for tx, ty in forged_grid.tiles()
              if (state := forged_grid.tile_state(tx, ty)) is not None]
    assert forged
    status = codec.encode(AgentStatus(mission=MISSION, agent="scout-2", epoch=99, t=5.0, robot="laikago",
                                      pose=Pose(p=(9.0, 9.0, 0.4), q=(0.0, 0.0, 0.0, 1.0)),
                                      twist=Twist(v=(0.0, 0.0, 0.0), w=(0.0, 0.0, 0.0))))
    answered: list[str] = []

    def forge(query: zenoh.Query) -> None:
        answered.append(str(query.key_expr))
        for tx, ty, payload in forged:
            query.reply(keys.state(MISSION, "scout-2", tx, ty), payload)
        query.drop()

    with zenoh.open(lock.client(free_endpoint, "scout-1")) as impostor:
        token = impostor.liveliness().declare_token(keys.agent_token(MISSION, "scout-2"))
        queryable = impostor.declare_queryable(keys.state_all(MISSION, "scout-2"), forge, complete=True)
        own_token = impostor.liveliness().declare_token(keys.agent_token(MISSION, "scout-1"))
        assert wait_for(lambda: service.registry.is_online(MISSION, "scout-1"), 5.0)  # its own keys work
        impostor.put(keys.delta(MISSION, "scout-2", *delta.tile), forged_delta)
        impostor.put(keys.status(MISSION, "scout-2"), status)
        impostor.put(keys.delta(MISSION, "scout-1", *delta.tile), forged_delta)  # payload says scout-2
        assert wait_for(lambda: any(d["reason"] == "mismatch" for d in service.registry.dead_letters()), 5.0)
        assert not service.registry.is_online(MISSION, "scout-2")
        mm = service.registry.mission(MISSION)
        assert mm is None or "scout-2" not in mm.agents or mm.applied("scout-2") == []

        real = LocalGrid(MISSION, "scout-2", epoch=7)
        observe(real, seed=2)
        with scout_node(free_endpoint, "scout-2", real, lock, fault_drop=1.0) as node:
            node.publish_deltas()
            node.publish_status()
            assert node.shutdown(timeout_s=15.0) == []  # healed through its own queryable only
        assert answered == []  # the forged queryable was never declared on the router, never asked
        service.flush(5.0)
        mm = service.registry.mission(MISSION)
        assert mm is not None
        want = merge_grids([real])
        with service.registry.lock:
            assert sorted(t for t in mm.tiles()) == sorted(want)
            got = {tile: mm.fused_tile(*tile) for tile in want}
            assert {e for e, *_ in mm.applied("scout-2")} == {7}
        for tile, data in want.items():
            assert_tile_close(got[tile], data, extremes=False, where=str(tile))
        for entity in (token, queryable, own_token):
            entity.undeclare()


def _router_with(endpoint: str, folder: Path, lock: Lock, acl: dict[str, object]) -> zenoh.Config:
    users = write_private(folder / "users", users_dictionary(load_auth_file(lock.auth_file)))  # type: ignore[arg-type]
    return zenoh.Config.from_json5(zenoh_config_json("router", listen=[endpoint], users_file=users,
                                                     access_control=acl))


def _serve_fused(router: zenoh.Session) -> list[zenoh.Queryable[None]]:
    def answer(query: zenoh.Query) -> None:
        query.reply(str(query.key_expr), b"ok")
        query.drop()

    return [router.declare_queryable(keys.all_fused_tasks(), answer),
            router.declare_queryable(keys.all_fused_applied(), answer)]


def _replies(session: zenoh.Session, key: str) -> list[bytes]:
    return [r.ok.payload.to_bytes() for r in session.get(key, timeout=2.0) if r.ok is not None]


def test_task_queryable_answers_its_own_scout_only(free_endpoint: str, tmp_path: Path, lock: Lock) -> None:
    acl = access_control(Roles.of(AGENTS))
    with zenoh.open(_router_with(free_endpoint, tmp_path, lock, acl)) as router:
        entities = _serve_fused(router)
        with zenoh.open(lock.client(free_endpoint, "scout-1")) as scout:
            time.sleep(0.3)  # the queryables' declarations reach the client
            assert _replies(scout, keys.fused_task(MISSION, "scout-1")) == [b"ok"]
            assert _replies(scout, keys.fused_task(MISSION, "scout-2")) == []
            assert _replies(scout, keys.fused_applied(MISSION, "scout-2")) == []
        for entity in entities:
            entity.undeclare()


def _what_reaches_the_scout(endpoint: str, folder: Path, lock: Lock, acl: dict[str, object]) -> dict[str, bool]:
    """Whether the scout gets an applied reply, a fused update, and the router's state query (answered)."""
    updates: list[bytes] = []
    asked: list[str] = []

    def state(query: zenoh.Query) -> None:
        asked.append(str(query.key_expr))
        query.reply(str(query.key_expr), b"state")
        query.drop()

    with zenoh.open(_router_with(endpoint, folder, lock, acl)) as router:
        entities = _serve_fused(router)
        with zenoh.open(lock.client(endpoint, "scout-1")) as scout:
            sub = scout.declare_subscriber(keys.fused_updates(MISSION), lambda s: updates.append(b"u"))
            q = scout.declare_queryable(keys.state_all(MISSION, "scout-1"), state, complete=True)
            time.sleep(0.3)  # declarations propagate
            applied = _replies(scout, keys.fused_applied(MISSION, "scout-1"))
            router.put(keys.fused_updates(MISSION), b"u")
            states = [r.ok for r in router.get(keys.state(MISSION, "scout-1", 0, 0), timeout=2.0,
                                               consolidation=zenoh.ConsolidationMode.NONE) if r.ok]
            wait_for(lambda: bool(updates), 1.0)
            sub.undeclare()
            q.undeclare()
        for entity in entities:
            entity.undeclare()
    return {"applied": bool(applied), "update": bool(updates), "state query": bool(asked),
            "state reply": bool(states)}


def test_without_egress_rules_nothing_reaches_the_scout(free_endpoint: str, tmp_path: Path, lock: Lock) -> None:
    """Under default deny the egress half is needed: with the ingress rules alone the scout's applied
    query, the fused updates and the server's state query all die at the router."""
    full = access_control(Roles.of(AGENTS))
    ingress_rules = [r for r in full["rules"] if r["flows"] == ["ingress"]]
    ingress_ids = {r["id"] for r in ingress_rules}
    ingress_only = {**full, "rules": ingress_rules,
                    "policies": [{**p, "rules": [i for i in p["rules"] if i in ingress_ids]} for p in full["policies"]]}
    everything = dict.fromkeys(("applied", "update", "state query", "state reply"), True)
    assert _what_reaches_the_scout(free_endpoint, tmp_path, lock, full) == everything
    nothing = dict.fromkeys(everything, False)
    assert _what_reaches_the_scout(free_endpoint, tmp_path, lock, ingress_only) == nothing


def test_no_secret_in_the_logs(free_endpoint: str, tmp_path: Path, lock: Lock,
                               caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.DEBUG)
    settings = FusionSettings(listen=[free_endpoint], db=tmp_path / "f.sqlite", **lock.server())
    with FusionService(settings) as svc:
        grid = LocalGrid(MISSION, "scout-1", epoch=3)
        observe(grid, seed=3)
        with scout_node(free_endpoint, "scout-1", grid, lock) as node:
            node.publish_deltas()
            assert node.shutdown(timeout_s=10.0) == []
        wrong = write_private(tmp_path / "wrong", "scout-2:guess\n")
        with pytest.raises(AgentSettingsError):
            scout_node(free_endpoint, "scout-2", LocalGrid(MISSION, "scout-2", epoch=1), lock,
                       zenoh_password_file=wrong).open()
        counters = json.dumps(dict(svc.registry.counters))
    shown = caplog.text + counters + repr(settings) + repr(svc.settings)
    for password in lock.passwords.values():
        assert password not in shown


def test_delta_type_is_the_wire_one() -> None:
    """The forged delta of the impersonation test is a real TileDelta (so its rejection is the policy's
    and the key check's doing, not a decoding error)."""
    grid = LocalGrid(MISSION, "scout-2", epoch=5)
    observe(grid, seed=4)
    (first, *_) = grid.take_deltas()
    assert isinstance(codec.decode_as(codec.encode(first), TileDelta), TileDelta)
    assert isinstance(first, TileDelta)
    assert TileState.KIND != TileDelta.KIND
