"""Deployment: ONNX export and an onnxruntime detector (:mod:`lxl.deploy.onnx`; needs the ``deploy`` extra)."""
