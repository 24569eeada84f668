import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
if "XDG_RUNTIME_DIR" not in os.environ:
    import tempfile
    _d = os.path.join(tempfile.gettempdir(), f"sim-eval-xdg-{os.getuid()}")
    os.makedirs(_d, mode=0o700, exist_ok=True)
    os.environ["XDG_RUNTIME_DIR"] = _d
