"""The built-in methods, plug-ins like any other: each is an entry point of the group
"harness.methods" in pyproject.toml, and its defaults are a YAML file in recipes/."""
