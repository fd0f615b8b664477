"""Five-axis support-free printing: point-cloud preprocessing, segmentation into components, and the
component tree (voxels, supervoxels, concavity, plane fitting, skeleton)."""
