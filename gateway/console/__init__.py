"""The operator's console: a Textual app in its own process (``python -m gateway.console``)."""
