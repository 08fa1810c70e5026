"""Verification suites and the report (JSON + HTML): Jacobians, shape, valence, size conformity, deviation from T0, layers, volume; imports vascfem, never imported by it."""
