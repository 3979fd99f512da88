"""A plug-in module for the sweep tests: importing it is all it does (they check that workers import it)."""
