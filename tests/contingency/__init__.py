"""Tests of contingency."""
