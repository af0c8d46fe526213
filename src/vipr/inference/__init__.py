"""Online ViPR: frame-by-frame inference, the ``vipr predict`` streaming command and ``vipr export``.

* :mod:`vipr.inference.frames`: frames from an image folder or a video, decoded and resized
  exactly as :func:`vipr.core.images.load_rgb` does for training.
* :mod:`vipr.inference.settings`: how a stage's inputs were prepared in training (read from its
  checkpoint or its run folder's ``config.yaml``).
* :mod:`vipr.inference.deployable`: the four networks of a frame step as plain ``nn.Module``\\ s
  (APR encoder, APR heads, RPR, PE); the eager path and the exported graphs.
* :mod:`vipr.inference.streaming`: :class:`StreamingViPR`, one encoder forward and one flow per
  frame, the pose of frame t once frame t+2 has arrived.
* :mod:`vipr.inference.window`: the same estimate computed window by window (the naive cost).
* :mod:`vipr.inference.command`, :mod:`vipr.inference.export`: the two commands.
"""

from vipr.inference.settings import InputSettings
from vipr.inference.streaming import LATENCY_FRAMES, StreamingPose, StreamingViPR

__all__ = ["InputSettings", "LATENCY_FRAMES", "StreamingPose", "StreamingViPR"]
