"""fourphase gateway: links, the controller, the real-time loop, the session recorder, the CLI."""
