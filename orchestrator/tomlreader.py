"""The TOML reader of the standard library (``tomllib``, Python >= 3.11), or on Python 3.10,
which pyproject allows, its backport ``tomli`` (the same API): one place for the fallback
that every reader of scenario files, calibration specs and archives needs."""
try:
    import tomllib
except ModuleNotFoundError:          # Python 3.10
    import tomli as tomllib

__all__ = ["tomllib"]
