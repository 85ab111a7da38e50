"""The installed package's version, without importing anything heavy (the CLI's --version)."""


def package_version():
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("usbl-homing")
    except PackageNotFoundError:  # run from a source tree
        return "unknown (not installed)"
