"""Learners: imitation (BC, BESO-ACT, Diffusion Policy) and, later, reinforcement learning."""
