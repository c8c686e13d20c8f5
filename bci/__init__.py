"""fesgate brain switch: detect foot motor imagery from one bipolar EEG channel (Cz-FCz)."""

__version__ = "0.1.0"
