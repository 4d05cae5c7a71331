"""What a person uses: the ``spiroflow`` command line (``cli`` and its ``cli_*`` command groups) and the
web app (``server`` starts it: the live simulation ``live``, the viser panel ``ui`` and ``scene``, the
REST API ``api``, the shared state ``state``, background ``jobs`` and the ``policies`` list)."""
