"""backend.training"""
