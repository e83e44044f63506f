"""backend.jobs"""
