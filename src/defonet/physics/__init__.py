"""defonet.physics"""
