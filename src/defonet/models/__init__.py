"""defonet.models"""
