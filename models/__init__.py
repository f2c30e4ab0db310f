"""models: training, validation, ONNX export and the onnxruntime-only runtime classifier.

Builds on perception's feature spec; the runtime module never imports scikit-learn or pickle.
"""
