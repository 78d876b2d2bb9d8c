"""Run infrastructure: checkpoints, seeding, distributed training, logging."""
