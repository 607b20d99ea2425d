"""defonet.evaluation"""
