"""backend.grasping"""
