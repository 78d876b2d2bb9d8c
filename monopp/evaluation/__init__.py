"""Evaluation: ground-truth export (KITTI LiDAR / annotated maps), metrics and crops."""
