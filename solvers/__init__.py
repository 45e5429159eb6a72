"""Benchmark entrants: one adapter per IK method or configuration, casmocap's own and peers'."""
