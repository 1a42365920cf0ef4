"""The `foxglove` service in a real graph (lockstep, real processes and Zenoh on loopback): a Foxglove
WebSocket client (locoman.foxglove_view.ws_client: the protocol's specification, subprotocol `foxglove.sdk.v1` or
`foxglove.websocket.v1`) connects,
subscribes to the scene topics and receives FrameTransforms and SceneUpdates of the running robot, decoded
with the official protobuf schemas. The service reads the view mirrors only while a client subscribes."""

from __future__ import annotations

import subprocess
import sys

from graphs import Graph, wait_for

from locoman.foxglove_view.entities import GEOMETRY, OVERLAYS, TRANSFORMS, WORLD
from locoman.foxglove_view.render import official_class
from locoman.foxglove_view.ws_client import SUBPROTOCOLS, FoxgloveClient
from locoman.schemas.graph import BY_NAME, FOXGLOVE
from locoman.schemas.keys import VIEWED
from locoman.schemas.messages import Diag
from locoman.shell.session import free_port

TOPICS = (TRANSFORMS, GEOMETRY, OVERLAYS)



def test_declared_off_by_default_reading_only_view_mirrors_and_sending_nothing():
    n = BY_NAME[FOXGLOVE]
    assert not n.enabled and n.outputs == ()
    assert {i.stream for i in n.inputs} <= {s.replace("*", a) for s in VIEWED for a in ("left", "right")} | set(VIEWED)
    assert all(i.latest and not i.tick for i in n.inputs)


def test_a_websocket_client_receives_transforms_and_scene_updates_from_a_running_graph():
    port = free_port()
    # (a long start timeout: on a loaded 2-core machine the participants can take over a minute to import)
    ov = {"clock": "lockstep", "foxglove": {"port": port}, "sim": {"base": "ideal", "lockstep_start_timeout_s": 240.0}}
    with Graph(ov, enable=("foxglove",), disable=("recorder", "panel")) as g:
        diag = g.collect(f"diag/{FOXGLOVE}", Diag)
        c = FoxgloveClient(f"ws://127.0.0.1:{port}")
        try:
            assert c.subprotocol in SUBPROTOCOLS
            c.wait_channels(TOPICS, 30)
            assert c.server_info is not None
            wait_for(lambda: diag.last() is not None, 30, "the foxglove service's diag")
            assert diag.last().counters.get("watching", 0.0) == 0.0  # nobody subscribed: no view subscription
            c.subscribe(TOPICS)
            got: dict[str, list] = {t: [] for t in TOPICS}
            for topic, _, data, ch in c.messages(120):
                assert ch["encoding"] == "protobuf"
                m = official_class(ch["schemaName"])()
                m.ParseFromString(data)
                got[topic].append(m)
                if all(len(v) >= 3 for k, v in got.items() if k != GEOMETRY) and got[GEOMETRY]:
                    break
        finally:
            c.close()
        assert all(got.values()), {k: len(v) for k, v in got.items()}
        assert {c.channels[t]["schemaName"] for t in TOPICS} == {"foxglove.FrameTransforms", "foxglove.SceneUpdate"}
        tf = got[TRANSFORMS][-1]
        par = {t.child_frame_id: t.parent_frame_id for t in tf.transforms}
        assert par["pelvis"] == WORLD and "torso_2" in par and "ball1" in par
        assert any(e.id == "body/pelvis" and e.frame_locked for e in got[GEOMETRY][0].entities)
        ents = {e.id: e for e in got[OVERLAYS][-1].entities}
        assert len(ents["left/vtr"].arrows) == 3 and len(ents["left/ellipsoid"].spheres) == 1  # the vtr service runs
        assert len(ents["left/thresholds"].spheres) == 9
        wait_for(lambda: diag.last().counters.get("frames", 0.0) >= 3, 30, "frames counted in the diag")
        # and `locoman echo` finds this graph (it says "no graph answers" only when none does: test_cli_messages)
        ep = g.overrides["zenoh"]["connect"][0]
        r = subprocess.run([sys.executable, "-m", "locoman.cli", "echo", "vtr", "-n", "1", "--set",
                            f'zenoh.connect=["{ep}"]'], capture_output=True, text=True, timeout=120)
        assert r.returncode == 0 and "locoman/centauro/vtr: {" in r.stdout, r.stderr
