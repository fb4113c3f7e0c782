"""Bundled robot descriptions, installed as the package-data subpackage ``rh5opt.robots``.

This file exists so that ``importlib.resources.files("rh5opt.robots")`` also works in an
editable install (setuptools' editable finder cannot import a namespace subpackage that
lives outside its parent's folder). Nothing is imported from here; see
``rh5opt/robots_registry.py``.
"""
