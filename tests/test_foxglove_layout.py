"""The Foxglove layout in deploy/foxglove.json: it is what `locoman.foxglove_view.layout` builds (so the two
cannot drift), its 3D panel shows the exported scene topics in the `world` frame, and each plotted path
names a recorded stream and a field that stream's message type has (per arm, beta, d, w and f on x, y, z)."""

from __future__ import annotations

import json
import re
import typing

import msgspec

from locoman.deploy import DEPLOY_DIR
from locoman.foxglove_view.entities import GEOMETRY, OVERLAYS, WORLD
from locoman.foxglove_view.layout import layout_json
from locoman.schemas.keys import ARMS, Keys
from locoman.schemas.messages import message_type

# a field of the message, or of one arm's part of a message of both arms (`vtr`: `.arms.left.beta_used[0]`)
PATH = re.compile(r'^"(?P<topic>[^"]+)"\.(?:arms\.(?P<arm>[a-z]+)\.)?(?P<field>[a-z_]+)\[(?P<i>[0-2])\]$')


def _panels(node, out):
    if isinstance(node, dict):
        if node.get("type") == "panel":
            out.append(node)
        for v in node.values():
            _panels(v, out)
    elif isinstance(node, list):
        for v in node:
            _panels(v, out)
    return out


def test_the_shipped_layout_is_the_generated_one():
    assert (DEPLOY_DIR / "foxglove.json").read_text() == layout_json()


def test_layout_panels_show_the_exported_scene_and_the_fig7_rows():
    panels = _panels(json.loads((DEPLOY_DIR / "foxglove.json").read_text()), [])
    (three_d,) = [p for p in panels if p["panelType"] == "ThreeDee"]
    assert three_d["config"]["fixedFrame"] == WORLD
    assert {GEOMETRY, OVERLAYS} <= set(three_d["config"]["topics"])
    plots = [p for p in panels if p["panelType"] == "Plot"]
    assert len(plots) == 9 * len(ARMS)  # beta, w, f x (x, y, z) per arm
    k = Keys()
    seen = set()
    for p in plots:
        for s in p["config"]["paths"]:
            m = PATH.match(s["value"])
            assert m, s["value"]
            topic, field, i = m["topic"], m["field"], int(m["i"])
            stream = topic.removeprefix(k.prefix + "/")
            tp = message_type(stream)
            if m["arm"] is not None:  # the arm's part: its struct is the type of the `arms` dict's values
                assert m["arm"] in ARMS and tp is not None, s["value"]
                tp = typing.get_args(typing.get_type_hints(tp)["arms"])[1]
                stream = f"{stream}/{m['arm']}"
            assert tp is not None and field in {f.name for f in msgspec.structs.fields(tp)}, s["value"]
            seen.add((stream, field, i))
    for a in ARMS:
        for i in range(3):
            assert {(f"vtr/{a}", "beta_used", i), (f"vtr/{a}", "d", i), (f"vtr/{a}", "w", i),
                    (f"operator/{a}/force", "f", i)} <= seen
