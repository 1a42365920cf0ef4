"""Foxglove: recorded sessions (`locoman export --foxglove`) and the live graph (the `foxglove` service) as
FrameTransforms and SceneUpdates for Foxglove's 3D panel, with the Foxglove SDK's well-known schemas."""
