"""Helpers the test modules import (``from helpers.objectives import make_world``): the root
conftest.py puts tests/ on ``sys.path``; only what a single concern needs lives here."""
