"""Open Zenoh sessions from config: explicit endpoints, multicast off unless asked."""

from __future__ import annotations

import json

import zenoh

from locoman.schemas.config import RouterConfig, ZenohConfig


def _base(config_file: str) -> zenoh.Config:
    return zenoh.Config.from_file(config_file) if config_file else zenoh.Config()


def zenoh_config(zc: ZenohConfig) -> zenoh.Config:
    c = _base(zc.config_file)
    c.insert_json5("mode", json.dumps(zc.mode))
    c.insert_json5("scouting/multicast/enabled", json.dumps(zc.multicast))
    c.insert_json5("connect/endpoints", json.dumps(zc.connect))
    if zc.mode == "peer":
        c.insert_json5("listen/endpoints", json.dumps(zc.listen))
        # Peers meet at the router and then talk directly (gossip), so a hop is one TCP link.
        c.insert_json5("scouting/gossip/enabled", "true")
    c.insert_json5("transport/link/tx/lease", str(zc.lease_ms))
    if zc.user:
        c.insert_json5("transport/auth/usrpwd/user", json.dumps(zc.user))
        c.insert_json5("transport/auth/usrpwd/password", json.dumps(zc.password))
    return c


def router_config(rc: RouterConfig, lease_ms: int = 2000) -> zenoh.Config:
    c = _base(rc.config_file)
    c.insert_json5("mode", '"router"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(rc.listen))
    c.insert_json5("transport/link/tx/lease", str(lease_ms))
    c.insert_json5("plugins_loading/enabled", "false")
    return c


def open_session(zc: ZenohConfig) -> zenoh.Session:
    zenoh.init_log_from_env_or("error")
    return zenoh.open(zenoh_config(zc))
