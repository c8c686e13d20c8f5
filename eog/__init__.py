"""fesgate gaze commands: 8 directions x 2 sizes from horizontal and vertical EOG."""

__version__ = "0.1.0"
