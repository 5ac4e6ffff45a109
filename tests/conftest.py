"""Test configuration. Its presence puts tests/ on sys.path, so shared helpers such as
``sigkill_helpers`` import from any test folder."""
