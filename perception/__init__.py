"""Seeing: camera geometry, boxes, detectors. Imports nothing from control/, data/ or
pipelines/ and needs no MuJoCo."""
