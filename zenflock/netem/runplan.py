"""The link plan of a `zenflock up --net SPEC` run: which relays the shaper runs and how the
agents are started so that every UAV-UAV and agent-bridge link crosses one.

Mesh: each agent listens on a fixed tcp port; for each UAV pair i < j a relay
``mesh/i-j`` listens on its own port and forwards to agent i's; agent j gets
``--peer tls/127.0.0.1:<relay>`` and every agent ``--no-autoconnect``, so UAV-UAV data
flows only through the relays (agents still reach the router and the bridge directly).
The endpoints take the router's scheme: ``tls/`` in a secure run (the relays forward TCP
bytes, so mutual TLS runs end to end through them), ``tcp/`` with ``--insecure``.
MAVLink: agents run with ``--port-offset B = A + AGENT_PORT_SHIFT`` while the bridge keeps
A; relay ``mavlink/k`` binds vehicle_port_B(k) (agent side, forwarding to the bridge's
vehicle_port_A(k) from agent_port_A(k)) and agent_port_A(k) (bridge side, forwarding to
the agent's agent_port_B(k)). Ground (only when the spec names it): relay ``ground`` in
front of the router, and the ground clients' configuration points at it.
"""

from __future__ import annotations

import dataclasses
import json
import socket
from pathlib import Path
from typing import Any

from zenflock.mav.ports import PortPlan
from zenflock.netem.shaper import TcpLinkPlan, UdpLinkPlan, plan_to_json
from zenflock.netem.spec import NetSpec

#: MAVLink port shift of the agents behind the relays (must exceed 254, the last UAV id,
#: so no agent-side port lands on a bridge-side one).
AGENT_PORT_SHIFT = 500
LOCALHOST = "127.0.0.1"


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOCALHOST, 0))
        return int(s.getsockname()[1])


def _endpoint_addr(endpoint: str) -> tuple[str, int]:
    host, _, port = endpoint.split("/", 1)[1].rpartition(":")
    return host, int(port)


@dataclasses.dataclass
class RunNetPlan:
    spec: NetSpec
    uav_ids: tuple[int, ...]
    bridge_offset: int
    agent_offset: int
    seed: int
    agent_listen: dict[int, int]
    mesh_relay: dict[tuple[int, int], int]
    ground_relay: int | None
    router: str
    control_port: int | None = None

    @classmethod
    def create(cls, spec: NetSpec, *, uav_ids: tuple[int, ...], port_offset: int, router: str,
               seed: int = 0) -> RunNetPlan:
        ids = tuple(sorted(uav_ids))
        listen = {u: free_tcp_port() for u in ids}
        relays = {(i, j): free_tcp_port() for i in ids for j in ids if i < j}
        ground = free_tcp_port() if "ground" in spec.classes() else None
        return cls(spec=spec, uav_ids=ids, bridge_offset=port_offset, agent_offset=port_offset + AGENT_PORT_SHIFT,
                   seed=seed, agent_listen=listen, mesh_relay=relays, ground_relay=ground, router=router)

    def links(self) -> tuple[list[TcpLinkPlan], list[UdpLinkPlan]]:
        tcp = [TcpLinkPlan(f"mesh/{i}-{j}", (LOCALHOST, port), (LOCALHOST, self.agent_listen[i]))
               for (i, j), port in self.mesh_relay.items()]
        if self.ground_relay is not None:
            tcp.append(TcpLinkPlan("ground", (LOCALHOST, self.ground_relay), _endpoint_addr(self.router)))
        a, b = PortPlan(port_offset=self.bridge_offset), PortPlan(port_offset=self.agent_offset)
        udp = [UdpLinkPlan(f"mavlink/{k}", a_bind=(LOCALHOST, b.vehicle_port(k)), a_peer=(LOCALHOST, b.agent_port(k)),
                           b_bind=(LOCALHOST, a.agent_port(k)), b_peer=(LOCALHOST, a.vehicle_port(k)))
               for k in self.uav_ids]
        return tcp, udp

    def shaper_args(self, out_dir: Path) -> list[str]:
        plan = out_dir / "net-plan.json"
        tcp, udp = self.links()
        plan.write_text(json.dumps(plan_to_json(tcp, udp), indent=2) + "\n")
        args = ["--plan", str(plan), "--seed", str(self.seed), "--control", "0"]
        if self.spec.text:
            args += ["--spec", self.spec.text]
        return args

    @property
    def proto(self) -> str:
        """The link scheme of every Zenoh endpoint of the run: the router's (tls or tcp)."""
        return self.router.partition("/")[0]

    def agent_args(self, uav_id: int) -> list[str]:
        """Extra agent arguments (the later --port-offset wins over the common one)."""
        args = ["--listen", f"{self.proto}/{LOCALHOST}:{self.agent_listen[uav_id]}", "--no-autoconnect",
                "--port-offset", str(self.agent_offset)]
        for (_i, j), port in self.mesh_relay.items():
            if j == uav_id:
                args += ["--peer", f"{self.proto}/{LOCALHOST}:{port}"]
        return args

    def client_endpoint(self) -> str:
        """Where ground clients connect: the ground relay if there is one, else the router."""
        return self.router if self.ground_relay is None else f"{self.proto}/{LOCALHOST}:{self.ground_relay}"

    @staticmethod
    def control_port_from(ready_line: str) -> int:
        return int(ready_line.split("control=", 1)[1].split()[0])

    def summary(self, logs: Path) -> dict[str, Any]:
        """For summary.json: the spec, the link plan and the shaper's final counters."""
        stats = None
        log = logs / "shaper.log"
        if log.exists():
            for line in log.read_text(errors="replace").splitlines():
                if line.startswith("SHAPER STATS "):
                    stats = json.loads(line[len("SHAPER STATS "):])
        return {"spec": self.spec.text, "seed": self.seed, "parts": self.spec.to_json(),
                "agent_port_offset": self.agent_offset, "links": stats}
