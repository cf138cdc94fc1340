"""A reproducibility benchmark harness for LiDAR semantic segmentation in small-data setups."""

__version__ = "0.1.0"
