"""``python -m jaxrl_approx``: the ``jaxrl-approx`` command (:mod:`jaxrl_approx.cli`)."""

import importlib
import sys

# The command is the top room; loaded by name so that this entry point adds no import edge of its own.
sys.exit(importlib.import_module("jaxrl_approx.cli").main())
