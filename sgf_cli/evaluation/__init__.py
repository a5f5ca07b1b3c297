"""Evaluation on the true reward, reward-recovery analysis, figures."""
