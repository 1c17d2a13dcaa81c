"""The package version, on the ground floor so that the CLI and the lab can print it without importing the
package root."""

__version__ = "0.1.0"
__all__ = ["__version__"]
