"""``python -m aerodamage ...`` runs the command line (:mod:`aerodamage.frontends.cli`)."""

from .frontends.cli import main

raise SystemExit(main())
