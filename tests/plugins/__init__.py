"""Effect plug-ins used by the synth tests (undeclared effects a test plants)."""
