"""The WaffleIron family (3PNet, WaffleIron, WaffleAndRange): points projected on 2D planes
and mixed there, its layers with their CPU kernels and products, the methods' recipes' code."""
