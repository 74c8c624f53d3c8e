"""The task files shipped with the package: the paper's three showcases."""
