"""sparsenav.features"""
