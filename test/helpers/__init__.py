"""Test-only code shared by several test modules."""
