"""The test suite; a package so that test modules can import the shared ``tests.helpers``."""
