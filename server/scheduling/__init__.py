"""Test scheduling: plans from recipes, the persistent queue and its runner."""
