"""The application: command line, configuration files, run directories and studies.

* :mod:`~jaxplat.app.cli` -- ``jaxplat modal/export/run NAME``;
* :mod:`~jaxplat.app.config` -- TOML configurations, overrides, validation;
* :mod:`~jaxplat.app.schema` -- ``Field`` and the base configuration keys;
* :mod:`~jaxplat.app.rundir` -- the run directory (``run.json``, atomic files);
* :mod:`~jaxplat.app.studies` -- the studies behind ``jaxplat run NAME``;
* ``jaxplat/app/experiments/NAME.toml`` -- the built-in experiments (package data).

Nothing below this package imports it (tests/test_structure.py).
"""
