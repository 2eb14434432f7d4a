"""The model shipped with groundrisk (ONNX + model card), the default for predict, evaluate and serve."""
