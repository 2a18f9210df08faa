"""The batched simulator: Taichi kernels over torch-owned state, and its numpy reference."""
