"""Views of the batched simulator: PettingZoo ParallelEnv, rsl-rl VecEnv, and the reward."""
