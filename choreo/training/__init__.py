"""DanceHAT training: losses, the training loop with MuJoCo in the loop, checkpoints, metrics, evaluation."""
