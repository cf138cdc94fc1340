"""The sparse-voxel family (Cylinder3D, 2DPASS): points in voxels, the sparse 3D convolution
backend (sparse/), the voxel input, batching and the sparse tensors' layer keys."""
