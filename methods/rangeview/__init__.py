"""The range-view family (FRNet, CENet): a scan as a spherical range image, the networks on
it, their input pipelines, losses and the back-projection of the image's labels to points."""
