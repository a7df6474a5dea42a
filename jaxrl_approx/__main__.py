"""``python -m jaxrl_approx``: the ``jaxrl-approx`` command (``jaxrl_approx.cli``)."""

import sys

from .cli import main

sys.exit(main())
