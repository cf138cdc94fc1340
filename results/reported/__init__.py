"""The paper's reported numbers, shipped in the wheel as the package harness_reported."""
