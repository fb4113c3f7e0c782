"""The shipped case files (TOML), installed as the package-data package ``rh5opt.problems``."""
