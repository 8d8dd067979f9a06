"""scene/readers"""
