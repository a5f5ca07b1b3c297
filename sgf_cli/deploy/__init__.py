"""ONNX export, policy runner, safety filter, fleet backends, the stand-in fleet."""
