"""Vision service: camera frames to timestamped ball measurements, dynamic ROI, pitcher hand."""
