"""sparsenav.training"""
