"""sparsenav.data"""
