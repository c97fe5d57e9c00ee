"""Seeing: camera geometry, boxes, detectors, the detector stage. Imports nothing from control/ or pipelines/, of
data/ only data.io (every file write goes through it), and needs no MuJoCo."""
