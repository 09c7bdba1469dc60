"""Characters and motions the workbench can load or generate."""
