"""Data: file formats, signed distance, samples and caches, synthetic humans, datasets, benchmark variants."""
