"""backend.analysis"""
