"""sparsenav.runtime"""
