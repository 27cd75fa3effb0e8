"""Python side of the vantage wire protocol."""
