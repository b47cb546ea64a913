"""A plug-in module that fails on import (for the bad-input tests)."""
raise ImportError("this plug-in needs a package that is not installed")
