"""Reports, pictures and videos of runs (`sim-eval report`, `sim-eval demo`,
`--video`). Importing this package does no work; the heavy parts (matplotlib,
the renderer, ffmpeg) load on first use."""
