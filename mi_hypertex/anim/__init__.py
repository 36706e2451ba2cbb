"""Direct animation (paper §4.1): keyframed parameters and morphs (:mod:`.timeline`),
one frame rendered with its statistics (:mod:`.renderer`), frame ranges rendered to
EXR/PNG/video (:mod:`.frames`), and frames farmed out as Ray tasks (:mod:`.farm`, needs
the ``anim`` extra).  Imports go one way: timeline ← renderer ← farm ← frames."""

from .frames import render_animation
from .renderer import FrameJob, FrameRenderer, KernelCounter, frame_seed
from .timeline import (INTERPOLATIONS, BoundTimeline, Timeline, TimelineError, Track,
                       parse_frames, resolve, side_file)

__all__ = ["FrameJob", "FrameRenderer", "KernelCounter", "frame_seed", "render_animation",
           "INTERPOLATIONS", "BoundTimeline", "Timeline", "TimelineError", "Track",
           "parse_frames", "resolve", "side_file"]
