"""The text formats every file and report goes through: ``safe_yaml`` (the one strict YAML reader
and writer: rig files, calibration files, meta snapshots) and ``jsonout`` (strict JSON: every
``--json`` object and the recordings' JSON, non-finite numbers as null)."""
