"""sparsenav.baseline"""
