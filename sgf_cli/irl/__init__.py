"""Discriminators (GAIL, AIRL), the SAD loss, the adversarial trainer."""
