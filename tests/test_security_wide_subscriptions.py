"""Wide subscriptions with the client configs `zenflock up` writes (issue 11, item 3).

One real secure run (router, bridge, three agents, recorder: `zenflock.launch.Run` through
`tests.runtime_fixtures.live_run`, its own keys in OUT/keys). Outside Zenoh sessions of
this process open with nothing but the run's generated `zenoh-client.json5` (observer) or
`zenoh-gcs.json5` (gcs), ONE session per (config, key expression): a session with a
narrower subscriber beside the wide one would hand the narrow one's samples to the wide one
locally and hide a refused declaration. Each subscribes (samples and liveliness tokens) on
``zenflock/**``, ``zenflock/*/**`` or ``**``.

"Nothing it may not" is made to be tried: a real peer holding UAV 3's certificate and none
of the swarm's rules puts outside the swarm (``zenflock/other/...``, the look-alike
``zenflock/<swarm>x/...``, ``elsewhere/...``) and forges UAV 2's state; the replay identity
puts on the live swarm. Their allowed twins (UAV 3 under its own key, the replay into
``<swarm>-replay``) are positive controls: they reach every wide subscriber, so the
absence of the others is the access control's doing. Loopback only; every process and
session closed. Times are wall seconds.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from tests.helpers_procs import free_port_offset
from tests.runtime_fixtures import live_run, up_options, wait_until
from zenflock import keys
from zenflock.config import load_scenario
from zenflock.net.zconfig import to_config
from zenflock.security import pki
from zenflock.security import zenoh_secure as zs

pytestmark = pytest.mark.timeout(120)

SC = load_scenario("default")
SWARM = SC.swarm
IDS = tuple(SC.uav_ids)
R = f"{keys.ROOT}/{SWARM}"
RR = f"{keys.ROOT}/{zs.replay_swarm(SWARM)}"
WIDE_KEYS = (f"{keys.ROOT}/**", f"{keys.ROOT}/*/**", "**")
CONFIGS = {pki.OBSERVER: "zenoh-client.json5", pki.GCS: "zenoh-gcs.json5"}
CASES = [(ident, ke) for ident in CONFIGS for ke in WIDE_KEYS]
N_ATTACK = 10  # samples per refused key

# the attackers' keys, payloads marked so a leak is recognised
OUTSIDE = (f"{keys.ROOT}/other/uav/3/state", f"{R}x/uav/3/state", "elsewhere/uav/3/state")
FORGED = (keys.state(SWARM, 2), b"wide-test forged by uav3")
REPLAY_LIVE = (keys.state(SWARM, 1), b"wide-test replay into the live swarm")
# their allowed twins (positive controls)
ROGUE_OWN = (f"{R}/uav/3/wide-test", b"wide-test uav3 own key")
REPLAY_OWN = (f"{RR}/uav/1/state", b"wide-test replay into the replay swarm")


def inside(key: str) -> bool:
    return key.startswith((f"{R}/", f"{RR}/"))


@dataclasses.dataclass
class Seen:
    """What one outside session received (appended from zenoh's threads)."""

    samples: list[tuple[str, bytes]] = dataclasses.field(default_factory=list)
    tokens: list[tuple[str, str]] = dataclasses.field(default_factory=list)  # (kind, key)

    def keys(self) -> set[str]:
        return {k for k, _ in list(self.samples)}

    def payloads(self) -> set[bytes]:
        return {p for _, p in list(self.samples)}

    def alive(self) -> set[str]:
        return {k for kind, k in list(self.tokens) if kind == "PUT"}

    def complete(self) -> bool:
        have = self.keys()
        return (all(keys.state(SWARM, k) in have and keys.sim_truth(SWARM, k) in have for k in IDS)
                and {keys.alive(SWARM, k) for k in IDS} <= self.alive())


@dataclasses.dataclass
class WideRun:
    seen: dict[tuple[str, str], Seen]
    headers: dict[str, str]
    router: dict[str, Any]
    refused_puts_sent: int
    wall_s: dict[str, float]


def _open_outside(path: Path, key_expr: str, seen: Seen) -> tuple[zenoh.Session, list[Any]]:
    """A session of an outside tool: only the generated config file."""
    s = zenoh.open(zenoh.Config.from_file(str(path)))
    subs = [
        s.declare_subscriber(key_expr, lambda smp: seen.samples.append((str(smp.key_expr), smp.payload.to_bytes()))),
        s.liveliness().declare_subscriber(
            key_expr, lambda smp: seen.tokens.append((str(smp.kind).rsplit(".", 1)[-1], str(smp.key_expr))),
            history=True),
    ]
    return s, subs


async def _wide_run(out: Path) -> WideRun:
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    wall: dict[str, float] = {}
    opts = up_options(out, port_offset=free_port_offset(), duration_s=60.0)
    seen = {case: Seen() for case in CASES}
    sessions: list[zenoh.Session] = []
    keep: list[Any] = []
    sent = 0
    async with live_run(opts) as run:
        wall["start"] = loop.time() - t0
        headers = {ident: (opts.out / name).read_text(encoding="utf-8") for ident, name in CONFIGS.items()}
        try:
            for (ident, ke), got in seen.items():
                s, subs = _open_outside(opts.out / CONFIGS[ident], ke, got)
                sessions.append(s)
                keep += subs
            # (bounded; on a timeout each case below says what its session lacks)
            with contextlib.suppress(AssertionError):
                await wait_until(lambda: all(g.complete() for g in seen.values()), 20.0,
                                 "every wide subscriber has every UAV's state, truth and alive token", poll_s=0.05)
            wall["all_received"] = loop.time() - t0

            sec = run.security
            rogue_settings = sec.peer(pki.uav_identity(3), listen=["tls/127.0.0.1:0"], connect=[run.o.router])
            rogue_settings.pop("access_control")  # a stolen certificate, none of the swarm's rules
            rogue = zenoh.open(to_config(rogue_settings))
            sessions.append(rogue)
            replay = zenoh.open(to_config(sec.client(pki.REPLAY, connect=[run.o.router])))
            sessions.append(replay)
            await wait_until(lambda: bool(list(rogue.info.routers_zid())), 10.0, "rogue linked to the router")
            await asyncio.sleep(0.3)  # let declarations settle

            block = zenoh.CongestionControl.BLOCK

            def attack() -> int:
                n = 0
                for i in range(N_ATTACK):
                    for key in OUTSIDE:
                        rogue.put(key, f"wide-test outside {i}".encode(), congestion_control=block)
                        n += 1
                    rogue.put(FORGED[0], FORGED[1], congestion_control=block)
                    replay.put(REPLAY_LIVE[0], REPLAY_LIVE[1], congestion_control=block)
                    n += 2
                    rogue.put(ROGUE_OWN[0], ROGUE_OWN[1], congestion_control=block)
                    replay.put(REPLAY_OWN[0], REPLAY_OWN[1], congestion_control=block)
                    time.sleep(0.01)
                return n

            sent = await loop.run_in_executor(None, attack)
            with contextlib.suppress(AssertionError):
                await wait_until(lambda: all({ROGUE_OWN[1], REPLAY_OWN[1]} <= g.payloads() for g in seen.values()),
                                 10.0, "the allowed twins reached every wide subscriber", poll_s=0.05)
            await asyncio.sleep(0.5)  # time for anything refused to leak, if it could
            wall["attacked"] = loop.time() - t0
        finally:
            for sub in keep:
                with contextlib.suppress(Exception):
                    sub.undeclare()
            for s in reversed(sessions):
                s.close()
    wall["stopped"] = loop.time() - t0
    router = json.loads((opts.out / "router.json").read_text(encoding="utf-8"))
    return WideRun(seen=seen, headers=headers, router=router, refused_puts_sent=sent, wall_s=wall)


@pytest.fixture(scope="module")
def wide_run(tmp_path_factory: pytest.TempPathFactory) -> WideRun:
    """One secure run shared by every case of this module."""
    res = asyncio.run(_wide_run(tmp_path_factory.mktemp("wide-run")))
    counts = {f"{i} {k}": (len(s.samples), len(s.alive())) for (i, k), s in res.seen.items()}
    print(f"\nwall s {res.wall_s}; (samples, alive tokens) per session {counts}; "
          f"router refused {res.router.get('acl_refused')}")
    return res


@pytest.mark.parametrize(("identity", "key_expr"), CASES, ids=[f"{i}-{k}" for i, k in CASES])
def test_wide_subscription_receives_the_whole_swarm(wide_run: WideRun, identity: str, key_expr: str) -> None:
    """GIVEN a secure run and an outside session opened from the run's config of `identity`
    WHEN it subscribes (samples and liveliness) on `key_expr` (wider than the swarm's rules)
    THEN it receives the state and sim truth of every UAV, every UAV's and the bridge's
    alive token, and the replay swarm's sample."""
    got = wide_run.seen[(identity, key_expr)]
    have = got.keys()
    for k in IDS:
        assert keys.state(SWARM, k) in have, (k, sorted(have))
        assert keys.sim_truth(SWARM, k) in have, (k, sorted(have))
    assert {keys.alive(SWARM, k) for k in IDS} | {f"{R}/sim/alive"} <= got.alive(), sorted(got.alive())
    assert REPLAY_OWN[0] in have and REPLAY_OWN[1] in got.payloads()
    assert ROGUE_OWN[1] in got.payloads()


@pytest.mark.parametrize(("identity", "key_expr"), CASES, ids=[f"{i}-{k}" for i, k in CASES])
def test_wide_subscription_receives_nothing_it_may_not(wide_run: WideRun, identity: str, key_expr: str) -> None:
    """GIVEN the same sessions WHEN a peer with UAV 3's certificate (and no rules of its own)
    put outside the swarm and forged UAV 2's state, and the replay identity put on the live
    swarm THEN none of it arrived: every received key and token is under R/** or RR/**, and
    no refused payload is among the samples."""
    got = wide_run.seen[(identity, key_expr)]
    outside = sorted(k for k in got.keys() | {k for _, k in got.tokens} if not inside(k))
    assert outside == [], outside[:5]
    payloads = got.payloads()
    assert FORGED[1] not in payloads and REPLAY_LIVE[1] not in payloads
    assert not any(p.startswith(b"wide-test outside") for p in payloads)


def test_the_router_counted_the_refused_puts(wide_run: WideRun) -> None:
    """THEN the router's own access control refused (and counted) at least every put of
    the attackers that was sent to it."""
    assert wide_run.router["secure"] is True
    assert wide_run.router["acl_refused"] >= wide_run.refused_puts_sent > 0, (
        wide_run.router, wide_run.refused_puts_sent)


def test_generated_configs_say_which_key_expressions_work(wide_run: WideRun) -> None:
    """THEN each generated config starts with a // comment naming its identity, the swarm's
    key expressions and the wide ones that work."""
    for ident, text in wide_run.headers.items():
        head = [ln for ln in text.splitlines() if ln.startswith("//")]
        assert head and text.startswith("//"), text[:200]
        joined = "\n".join(head)
        assert f"'{ident}'" in joined
        for ke in (f"{R}/**", f"{RR}/**", *WIDE_KEYS):
            assert ke in joined, (ke, joined)


def test_only_subscriber_declarations_are_wide() -> None:
    """GIVEN the swarm's ACL THEN ``**`` appears only on subscriber / liveliness subscriber
    declarations and liveliness queries (gcs, observer, router, and every node's own),
    never on data, tokens, queryables, replies or gets; what gcs and observer receive is
    still R/** and RR/**; UAVs and the bridge declare only what they read."""
    acl = zs.swarm_acl(SWARM, IDS)
    rules = {r["id"]: r for r in acl["rules"]}
    wide_messages = {"declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"}
    wide_rules = {rid for rid, r in rules.items() if "**" in r["key_exprs"]}
    for rid in wide_rules:
        assert set(rules[rid]["messages"]) <= wide_messages, rules[rid]
    assert wide_rules == {"egress-own-subscriptions"} | {
        f"{i}-{k}" for i in (pki.GCS, pki.OBSERVER, pki.ROUTER) for k in ("in-subscribe", "in-watch")}
    assert rules["egress-own-declarations"]["key_exprs"] == [f"{R}/**", f"{RR}/**"]
    for ident in (pki.GCS, pki.OBSERVER, pki.ROUTER):
        assert rules[f"{ident}-out-data"]["key_exprs"] == [f"{R}/**", f"{RR}/**"]
        assert rules[f"{ident}-out-token"]["key_exprs"] == [f"{R}/**", f"{RR}/**"]
    assert "observer-in-put" not in rules and "observer-in-token" not in rules
    assert rules["replay-in-put"]["key_exprs"] == [f"{RR}/**"]
    for k in IDS:
        g = zs.grants(pki.uav_identity(k), SWARM)
        assert rules[f"uav{k}-in-subscribe"]["key_exprs"] == list(g.subscribe)
        assert rules[f"uav{k}-in-put"]["key_exprs"] == [f"{R}/uav/{k}/**"]
    assert all("egress-own-subscriptions" in p["rules"] for p in acl["policies"])
