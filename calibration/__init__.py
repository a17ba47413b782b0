"""Calibration procedures for c_p, c_s and zero offsets, and calibration files with provenance."""
