"""Evaluation: GT export, metrics, crops, scale recovery, the depth evaluator, odometry ATE."""
