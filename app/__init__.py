"""The spiroflow command line, and later the FastAPI + viser web app."""
