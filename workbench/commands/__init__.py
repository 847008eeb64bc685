"""CLI subcommands kept in their own modules (see ``workbench.cli``: ``_SIMULATE_PLUGINS``,
``_IDENTIFY_PLUGINS``)."""
