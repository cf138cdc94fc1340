"""Dataset readers (real on-disk formats) and the simulated-LiDAR toy dataset."""
