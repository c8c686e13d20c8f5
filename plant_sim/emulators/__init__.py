"""Emulated stimulators, so that the whole system runs without hardware."""
