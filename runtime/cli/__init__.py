"""Runtime sub-commands of ``vitac`` (each module: ``add_arguments`` and ``run``)."""
