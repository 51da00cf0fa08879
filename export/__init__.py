"""vitac.export: checkpoint -> one self-describing ONNX file, verified against PyTorch."""
