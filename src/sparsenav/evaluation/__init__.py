"""sparsenav.evaluation"""
