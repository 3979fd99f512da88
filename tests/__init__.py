"""The test suite (a package: test modules import their helpers from :mod:`tests.helpers`)."""
