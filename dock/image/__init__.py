"""Actor images: export and signing, closed-loop runs of an image, NIR graphs and their cross-check."""
