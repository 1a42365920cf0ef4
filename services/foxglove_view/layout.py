"""The Foxglove layout shipped in `deploy/foxglove.json`, built with the Foxglove SDK's layout types
(`foxglove.layouts`): a 3D panel (fixed frame `world`, the scene topics of `entities`) beside, per arm (a
tab each), the paper's Fig. 7 rows for torso_2's x, y, z: beta (Eq. 4, as the weight used it) with the
threshold d (dashed; the 3D panel's spheres mark d - Delta, d and d + Delta), the weight w (Eq. 5), and the
operator's force f (Eq. 9). Plain field paths only: no FoxQL arithmetic, which older Foxglove versions lack.

`python -m locoman.foxglove_view.layout [ROBOT] > deploy/foxglove.json` writes it (tests/test_foxglove_layout.py
checks that the file is this output, so the two cannot drift). Topic names hold `/` without a leading one,
so the plot paths quote them (`"locoman/centauro/vtr/left".beta_used[0]`).
"""

from __future__ import annotations

import json
import sys

import foxglove.layouts as fl

from locoman.panel import overlays as ov
from locoman.schemas.keys import ARMS, DEFAULT_ROBOT, OPERATOR_FORCE, VTR, Keys

from .entities import GEOMETRY, OVERLAYS, WORLD

AXES = "xyz"
GREY = (90, 90, 90)
# (row title, stream, [(field, label, line style)]) of the Fig. 7 rows
ROWS = (
    ("beta", VTR, (("beta_used", "beta", "solid"), ("d", "d", "dashed"))),
    ("w", VTR, (("w", "w", "solid"),)),
    ("f [N]", OPERATOR_FORCE, (("f", "f", "solid"),)),
)


def _hex(rgb) -> str:
    return "#" + "".join(f"{int(c):02x}" for c in rgb)


def _series(topic: str, field: str, i: int, label: str, style: str, rgb) -> fl.PlotSeries:
    return fl.PlotSeries(value=f'"{topic}".{field}[{i}]', label=f"{label} {AXES[i]}", color=_hex(rgb), line_style=style,
                         timestamp_method="receiveTime", enabled=True)


def arm_plots(keys: Keys, arm: str) -> fl.SplitContainer:
    """Rows beta, w, f; columns x, y, z (the axis colour of the VTR arrows)."""
    rows = []
    for title, stream, fields in ROWS:
        topic = keys.key(stream.format(arm=arm))
        cols = [fl.SplitItem(content=fl.PlotPanel(
            title=f"{arm} {title} {AXES[i]}",
            config=fl.PlotConfig(paths=[_series(topic, f"arms.{arm}.{f}" if stream == VTR else f, i, lab, st,
                                                ov.AXIS_RGB[i] if st == "solid" else GREY)
                                        for f, lab, st in fields], show_legend=True, legend_display="floating",
                                 is_synced=True, x_axis_val="timestamp")))
            for i in range(3)]
        rows.append(fl.SplitItem(content=fl.SplitContainer(direction="row", items=cols)))
    return fl.SplitContainer(direction="column", items=rows)


def layout(robot: str = DEFAULT_ROBOT) -> fl.Layout:
    keys = Keys(robot)
    three_d = fl.ThreeDeePanel(title="robot, VTR and thresholds", config=fl.ThreeDeeConfig(
        fixed_frame=WORLD, follow_tf=WORLD, follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=4.0, phi=60.0, theta_offset=-60.0, target=(0.7, 0.2, 0.9),
                                            perspective=True),
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(visible=False)),
        topics={GEOMETRY: fl.BaseRendererSceneUpdateTopicSettings(visible=True),
                OVERLAYS: fl.BaseRendererSceneUpdateTopicSettings(visible=True)}))
    tabs = fl.TabContainer(tabs=[fl.TabItem(title=f"{a} arm (Fig. 7)", content=arm_plots(keys, a)) for a in ARMS])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=1.0, content=three_d), fl.SplitItem(proportion=1.4, content=tabs)]))


def layout_json(robot: str = DEFAULT_ROBOT) -> str:
    """The layout as the file holds it (indented JSON, one trailing newline)."""
    return json.dumps(json.loads(layout(robot).to_json()), indent=1) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json(*sys.argv[1:2]))
