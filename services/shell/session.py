"""Open Zenoh sessions from config: explicit endpoints, multicast off unless asked.

Order: the `config_file` JSON5 (if any) first, then every field that is set, so a field always wins over the
file and an unset field (empty string / list) leaves whatever the file says. Across hosts (deploy/two-host):
user/password authentication (`user`, `password` presented; `users_file` checked), TLS with a private CA
(`tls_*`, mutual with `tls_mtls`), and on the router an access-control list from its `config_file`.
"""

from __future__ import annotations

import json
import socket

import zenoh

from locoman.schemas.config import RouterConfig, ZenohConfig


def _base(config_file: str) -> zenoh.Config:
    return zenoh.Config.from_file(config_file) if config_file else zenoh.Config()


def _set(c: zenoh.Config, key: str, value) -> None:
    c.insert_json5(key, json.dumps(value))


def _security(c: zenoh.Config, x: ZenohConfig | RouterConfig) -> None:
    """User/password and TLS settings shared by sessions and routers (only those that are set)."""
    if x.user:
        _set(c, "transport/auth/usrpwd/user", x.user)
        _set(c, "transport/auth/usrpwd/password", x.password)
    if x.users_file:
        _set(c, "transport/auth/usrpwd/dictionary_file", x.users_file)
    if x.tls_root_ca:
        _set(c, "transport/link/tls/root_ca_certificate", x.tls_root_ca)
    if x.tls_certificate:
        # The same identity whichever way the link goes: accepted (listen) or opened (connect, mTLS).
        _set(c, "transport/link/tls/listen_certificate", x.tls_certificate)
        _set(c, "transport/link/tls/connect_certificate", x.tls_certificate)
    if x.tls_private_key:
        _set(c, "transport/link/tls/listen_private_key", x.tls_private_key)
        _set(c, "transport/link/tls/connect_private_key", x.tls_private_key)
    if x.tls_mtls:
        _set(c, "transport/link/tls/enable_mtls", True)


def _link_timing(c: zenoh.Config, zc: ZenohConfig) -> None:
    """The link settings a router shares with the graph's sessions: lease, keep-alives, shared memory."""
    _set(c, "transport/link/tx/lease", zc.lease_ms)
    _set(c, "transport/link/tx/keep_alive", zc.keep_alive)
    _set(c, "transport/shared_memory/enabled", zc.shared_memory)


def zenoh_config(zc: ZenohConfig) -> zenoh.Config:
    c = _base(zc.config_file)
    _set(c, "mode", zc.mode)
    _set(c, "scouting/multicast/enabled", zc.multicast)
    _set(c, "connect/endpoints", zc.connect)
    if zc.mode == "peer":
        _set(c, "listen/endpoints", zc.listen)
        # Peers meet at the router and then talk directly (gossip), so a hop is one TCP link. They link by
        # gossip to other peers only: a router is reached through `connect`, never because another node
        # advertised it (across hosts, a remote router must not become a way around the local one). Of two
        # peers that learn of each other, only the one with the greater id dials: when both dial at once,
        # each side can refuse the other's link as a duplicate (more likely with authentication, whose
        # handshake is longer), and then they stay apart until the next gossip round.
        _set(c, "scouting/gossip/enabled", True)
        _set(c, "scouting/gossip/autoconnect", {"router": [], "peer": ["peer"]})
        _set(c, "scouting/gossip/autoconnect_strategy", {"peer": {"to_router": "always", "to_peer": "greater-zid"}})
    else:
        _set(c, "connect/timeout_ms", zc.connect_timeout_ms)
    _link_timing(c, zc)
    _security(c, zc)
    return c


def router_config(rc: RouterConfig, link: ZenohConfig | None = None) -> zenoh.Config:
    """`link`: the graph's session settings, whose lease and keep-alives the router's links share."""
    c = _base(rc.config_file)
    _set(c, "mode", "router")
    _set(c, "scouting/multicast/enabled", False)
    _set(c, "listen/endpoints", rc.listen)
    if rc.connect:
        _set(c, "connect/endpoints", rc.connect)
    _link_timing(c, link or ZenohConfig())
    _set(c, "plugins_loading/enabled", False)
    _security(c, rc)
    return c


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` right now (the OS picks it), for endpoints of throwaway graphs."""
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def open_session(zc: ZenohConfig) -> zenoh.Session:
    """(A service's input at a lower rate than its stream's is not a downsampling rule here: a rule drops the
    samples after Zenoh's receive path, which costs the receiver about as much as taking them. Its publisher puts
    a copy at that rate instead: `@op/...`, `@watch/...`, schemas/keys.py.)"""
    zenoh.init_log_from_env_or("error")
    return zenoh.open(zenoh_config(zc))
