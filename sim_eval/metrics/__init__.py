"""GRNR metrics (docs/metrics.md): rasterisation, per-sample scores, summaries."""

from .accumulator import MetricAccumulator
from .functional import (
    DISTANCE_BINS,
    K_STEPS,
    P_THRESHOLDS,
    SAMPLE_TYPES,
    SampleRecord,
    as_record,
    distance_bin,
    existence_outcome,
    mask_iou,
    p_iou,
    sample_scores,
    siou_at_k,
    summarize,
)
from .raster import INVALID_REASONS, WARNING_REASONS, rasterize_polygons, validate_polygon

__all__ = [
    "DISTANCE_BINS",
    "INVALID_REASONS",
    "K_STEPS",
    "MetricAccumulator",
    "P_THRESHOLDS",
    "SAMPLE_TYPES",
    "SampleRecord",
    "WARNING_REASONS",
    "as_record",
    "distance_bin",
    "existence_outcome",
    "mask_iou",
    "p_iou",
    "rasterize_polygons",
    "sample_scores",
    "siou_at_k",
    "summarize",
    "validate_polygon",
]
