"""defonet.planning"""
