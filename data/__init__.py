"""Dataset generation for the detector: random-camera scenes rendered to images with
amodal COCO annotations (`make dataset`)."""
