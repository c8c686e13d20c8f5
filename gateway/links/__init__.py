"""Stimulator links (issue #6): so far the ScienceMode2 frame codec (:mod:`.sm2_frames`)."""
